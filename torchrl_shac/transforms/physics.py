"""``PhysicsVariation``: per-world physics parameters set at reset (fixed values, a grid, or randomised).

Works with any env that carries its physics parameters per world under ``("params", name)`` in
the TensorDict and reads them from there at every step, as :class:`torchrl_shac.envs.WarpEnv` does.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection, Mapping, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs.transforms import Transform

from torchrl_shac._validation import is_integral, is_real
from torchrl_shac.transforms._seeding import OwnGenerator

__all__ = ["PhysicsVariation"]


def _finite_float(what: str, value: object) -> float:
    if not is_real(value):
        raise TypeError(f"{what} must be a real number, got {type(value).__name__} {value!r}.")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value!r}.")
    return value


def _check_name(arg: str, name: object) -> str:
    if not isinstance(name, str) or not name:
        raise TypeError(f"{arg}: parameter names must be non-empty strings, got {name!r}.")
    return name


class PhysicsVariation(OwnGenerator, Transform):
    """Sets the per-world physics parameters ``("params", name)`` at every reset.

    Three modes, which can be combined on disjoint parameter names:

    * **fixed** (``fixed={name: value}`` or :meth:`PhysicsVariation.fixed`): every world gets
      ``value`` (a float, or a tensor of per-world values broadcastable to the env's batch shape).
    * **grid** (``grid={name: [v0, v1, ...]}`` or :meth:`PhysicsVariation.grid`): the Cartesian
      product of the axes, in the order given (last axis fastest), is a list of ``G`` grid points;
      world ``i`` gets grid point ``i // repeats`` (worlds ``[p * repeats, (p + 1) * repeats)`` share
      point ``p``). A ``ke x kd`` grid times ``R`` rollouts is thus one batched rollout of
      ``G * R`` worlds; :meth:`assignment`, :attr:`grid_points` and :meth:`group_by_point` map the
      worlds back to the grid. The env must have exactly ``G * repeats`` worlds.
    * **random** (``ranges={name: (low, high)}`` or :meth:`PhysicsVariation.random`; domain
      randomisation): ``U(low, high)``, or log-uniform for the names in ``log_uniform``, drawn from
      the transform's own :class:`torch.Generator` at every reset of a world. A partial reset
      (``"_reset"`` mask) resamples only the reset worlds; the generator advances by the same
      amount whatever the mask, so a run is reproducible from ``seed``.

    Parameters not named keep the env's own values (its defaults, see
    :meth:`~torchrl_shac.envs.WarpEnv.set_physics_params`). A TorchRL transform's ``_reset`` runs
    after the base env's ``_reset``: the values written here replace the env's in the reset
    output, and the env's next ``_step`` reads them from the TensorDict. Worlds that are not
    reset keep their parameters. Names (and the grid's world count) are checked against the parent
    env's ``observation_spec[params_key]`` when the env builds its specs (TorchRL does that lazily:
    at the first reset, spec access or :func:`~torchrl.envs.utils.check_env_specs`).

    Worlds are counted over the env's whole batch (flattened row-major), so the transform also
    works on top of a :class:`~torchrl.envs.SerialEnv` of Warp envs.

    Keyword Args:
        fixed: name -> value.
        grid: name -> 1-D sequence of values (the grid axes).
        ranges: name -> ``(low, high)`` with ``low <= high`` (``low > 0`` when log-uniform).
        repeats: worlds per grid point (``>= 1``; only with ``grid``).
        log_uniform: ``True`` (all ``ranges``) or a collection of names of ``ranges`` to sample
            log-uniformly.
        params_key: key of the parameters' sub-TensorDict (default ``"params"``).
        generator: :class:`torch.Generator` for the random mode (default: the transform's own,
            created on the env's device at the first reset).
        seed: seed of the generator (``None``: drawn from torch's default RNG, or, with an explicit
            ``generator``, that generator as it is); see :meth:`set_seed`.

    Raises:
        ValueError: no parameter given, a name in two modes, an empty or multi-dimensional grid
            axis, a non-finite value, a bad range or ``repeats``, and (once attached, see above)
            unknown names, which the message lists with the valid ones, an env without
            ``params_key``, or a world count that is not ``grid size x repeats``.
        TypeError: a value that is not a number, a grid axis that is not a sequence, or a
            parameter name or ``params_key`` that is not a non-empty string.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_shac.envs import make_env
        >>> from torchrl_shac.transforms import PhysicsVariation
        >>> t = PhysicsVariation.grid(gravity=[5.0, 10.0], pole_mass=[1.0, 2.0, 4.0], repeats=2)
        >>> t.num_grid_points, t.grid_shape
        (6, (2, 3))
        >>> env = TransformedEnv(make_env("cartpole_swingup", num_envs=12, seed=0), t)
        >>> td = env.reset()
        >>> td["params", "pole_mass"][:6]
        tensor([1., 1., 2., 2., 4., 4.])
        >>> t.assignment()[:6]
        tensor([0, 0, 1, 1, 2, 2])
        >>> t.group_by_point(td["params", "gravity"]).shape  # [points, repeats]
        torch.Size([6, 2])
        >>> dr = PhysicsVariation.random(gravity=(5.0, 15.0), seed=0)
        >>> env = TransformedEnv(make_env("cartpole_swingup", num_envs=4, seed=0), dr)
        >>> g = env.reset()["params", "gravity"]
        >>> bool(((g >= 5.0) & (g <= 15.0)).all())
        True
    """

    def __init__(
        self,
        *,
        fixed: Mapping[str, float | torch.Tensor] | None = None,
        grid: Mapping[str, Sequence[float]] | None = None,
        ranges: Mapping[str, tuple[float, float]] | None = None,
        repeats: int = 1,
        log_uniform: bool | Collection[str] = False,
        params_key: str = "params",
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(in_keys=[], out_keys=[])
        fixed = dict(fixed or {})
        grid = dict(grid or {})
        ranges = dict(ranges or {})
        if not (fixed or grid or ranges):
            raise ValueError(
                "PhysicsVariation needs at least one parameter: pass fixed={...}, grid={...} or ranges={...} "
                "(or use PhysicsVariation.fixed/.grid/.random)."
            )
        seen: dict[str, str] = {}
        for mode, mapping in (("fixed", fixed), ("grid", grid), ("ranges", ranges)):
            for name in mapping:
                _check_name(mode, name)
                if name in seen:
                    raise ValueError(
                        f"physics parameter {name!r} is given in both {seen[name]}= and {mode}=; give each name once."
                    )
                seen[name] = mode
        if not isinstance(params_key, str) or not params_key:
            raise TypeError(f"params_key must be a non-empty str, got {params_key!r}.")
        self.params_key = params_key

        self.fixed_values: dict[str, float | torch.Tensor] = {}
        for name, value in fixed.items():
            if isinstance(value, torch.Tensor):
                if not value.dtype.is_floating_point or not torch.isfinite(value).all():
                    raise ValueError(f"fixed[{name!r}] must be a finite floating-point tensor.")
                self.fixed_values[name] = value.detach().clone()
            else:
                self.fixed_values[name] = _finite_float(f"fixed[{name!r}]", value)

        self.grid_axes: dict[str, list[float]] = {}
        for name, axis in grid.items():
            if isinstance(axis, torch.Tensor):
                if axis.dim() > 1:
                    raise ValueError(f"grid[{name!r}] must be a 1-D axis of values, got a tensor of shape "
                                     f"{tuple(axis.shape)}; each parameter takes its own axis, the grid is "
                                     "their product.")
                axis = axis.reshape(-1).tolist()
            if isinstance(axis, (str, bytes)) or not isinstance(axis, Sequence):
                raise TypeError(f"grid[{name!r}] must be a sequence of values, got {axis!r}.")
            if len(axis) == 0:
                raise ValueError(f"grid[{name!r}] is empty; give at least one value per grid axis.")
            self.grid_axes[name] = [_finite_float(f"grid[{name!r}][{i}]", v) for i, v in enumerate(axis)]
        if not is_integral(repeats) or repeats < 1:
            raise ValueError(f"repeats must be a positive int (worlds per grid point), got repeats={repeats!r}.")
        if repeats != 1 and not self.grid_axes:
            raise ValueError(f"repeats={repeats} only applies to a grid; pass grid={{...}} or leave repeats=1.")
        self._repeats = int(repeats)

        if isinstance(log_uniform, bool):
            log_names = set(ranges) if log_uniform else set()
        elif isinstance(log_uniform, str):
            log_names = {log_uniform}
        else:
            log_names = set(log_uniform)
        unknown = log_names - set(ranges)
        if unknown:
            raise ValueError(
                f"log_uniform names {sorted(unknown)} are not in ranges= ({sorted(ranges)}); log-uniform sampling "
                "applies to random ranges only."
            )
        self.ranges: dict[str, tuple[float, float]] = {}
        for name, bounds in ranges.items():
            if isinstance(bounds, torch.Tensor):
                bounds = bounds.tolist()
            if isinstance(bounds, (str, bytes)) or not isinstance(bounds, Sequence) or len(bounds) != 2:
                raise ValueError(f"ranges[{name!r}] must be a (low, high) pair, got {bounds!r}.")
            lo = _finite_float(f"ranges[{name!r}] low", bounds[0])
            hi = _finite_float(f"ranges[{name!r}] high", bounds[1])
            if lo > hi:
                raise ValueError(f"ranges[{name!r}] = ({lo}, {hi}) has low > high; give (low, high) with low <= high.")
            if name in log_names and lo <= 0:
                raise ValueError(f"ranges[{name!r}] = ({lo}, {hi}) is log-uniform and needs low > 0.")
            self.ranges[name] = (lo, hi)
        self.log_uniform: frozenset[str] = frozenset(log_names)

        self._grid_cache: dict[tuple[torch.device, torch.dtype], dict[str, torch.Tensor]] = {}
        self._init_generator(generator, seed)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def fixed(cls, *, params_key: str = "params", **values: float | torch.Tensor) -> PhysicsVariation:
        """Every world gets the given values, e.g. ``PhysicsVariation.fixed(gravity=0.0)``."""
        return cls(fixed=values, params_key=params_key)

    @classmethod
    def grid(cls, *, repeats: int = 1, params_key: str = "params", **axes: Sequence[float]) -> PhysicsVariation:
        """A grid of values, e.g. ``PhysicsVariation.grid(contact_ke=[...], contact_kd=[...], repeats=100)``."""
        return cls(grid=axes, repeats=repeats, params_key=params_key)

    @classmethod
    def random(
        cls,
        *,
        log_uniform: bool | Collection[str] = False,
        seed: int | None = None,
        generator: torch.Generator | None = None,
        params_key: str = "params",
        **ranges: tuple[float, float],
    ) -> PhysicsVariation:
        """Domain randomisation, e.g. ``PhysicsVariation.random(contact_mu=(0.5, 1.5), seed=0)``."""
        return cls(ranges=ranges, log_uniform=log_uniform, seed=seed, generator=generator, params_key=params_key)

    # ------------------------------------------------------------------ public API
    @property
    def names(self) -> list[str]:
        """All parameter names this transform sets."""
        return [*self.fixed_values, *self.grid_axes, *self.ranges]

    @property
    def repeats(self) -> int:
        """Worlds per grid point."""
        return self._repeats

    @property
    def grid_shape(self) -> tuple[int, ...]:
        """Length of each grid axis, in the order given (``()`` without a grid)."""
        return tuple(len(v) for v in self.grid_axes.values())

    @property
    def num_grid_points(self) -> int:
        """Number of grid points ``G`` (1 without a grid)."""
        return math.prod(self.grid_shape)

    @property
    def num_worlds(self) -> int | None:
        """Worlds the grid needs (``G * repeats``), or ``None`` without a grid."""
        return self.num_grid_points * self._repeats if self.grid_axes else None

    @property
    def grid_points(self) -> dict[str, torch.Tensor]:
        """name -> float32 tensor ``[G]``: the value of each parameter at each grid point."""
        if not self.grid_axes:
            return {}
        points = list(itertools.product(*self.grid_axes.values()))
        table = torch.tensor(points, dtype=torch.float32).reshape(len(points), len(self.grid_axes))
        return {name: table[:, j].clone() for j, name in enumerate(self.grid_axes)}

    def assignment(self, num_worlds: int | None = None) -> torch.Tensor:
        """Grid-point index of every world (int64 ``[num_worlds]``, flattened over the batch).

        Without a grid all worlds are point 0; ``num_worlds`` then defaults to the parent env's
        world count.
        """
        if self.grid_axes:
            if num_worlds is not None:
                self._check_world_count(int(num_worlds))
            return torch.arange(self.num_grid_points).repeat_interleave(self._repeats)
        if num_worlds is None:
            parent = self.parent
            if parent is None:
                raise ValueError("assignment() without a grid needs num_worlds= (or an attached env).")
            num_worlds = parent.batch_size.numel()
        return torch.zeros(int(num_worlds), dtype=torch.int64)

    def group_by_point(self, values: torch.Tensor) -> torch.Tensor:
        """Reshape per-world ``values`` ``[G * repeats, ...]`` to ``[G, repeats, ...]``.

        E.g. ``t.group_by_point(returns).mean(1)`` is the mean return at each grid point (flatten
        a multi-dimensional batch first, row-major).
        """
        g, r = self.num_grid_points, self._repeats
        if values.ndim == 0 or values.shape[0] != g * r:
            raise ValueError(
                f"group_by_point: values of shape {tuple(values.shape)} do not have {g * r} worlds "
                f"({g} grid points x repeats={r}) along their leading dimension; flatten the batch first."
            )
        return values.reshape(g, r, *values.shape[1:])

    # ------------------------------------------------------------------ validation
    def _check_world_count(self, n: int) -> None:
        if self.grid_axes and n != self.num_grid_points * self._repeats:
            g, r = self.num_grid_points, self._repeats
            shape = " x ".join(str(s) for s in self.grid_shape)
            hint = f"num_envs={g * r}"
            if n % g == 0:
                hint += f" or repeats={n // g}"
            raise ValueError(
                f"PhysicsVariation grid over {list(self.grid_axes)} has {shape} = {g} points x repeats={r} = "
                f"{g * r} worlds, but the env has {n} worlds; use {hint}."
            )

    def _check_names(self, available: Collection[str]) -> None:
        unknown = [n for n in self.names if n not in available]
        if unknown:
            raise ValueError(
                f"PhysicsVariation: unknown physics parameter(s) {unknown}; the env carries "
                f"{self.params_key!r} entries {sorted(available)}. Use one of those names."
            )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.params_key not in observation_spec.keys():
            raise ValueError(
                f"PhysicsVariation needs an env with per-world physics parameters under ({self.params_key!r}, name) "
                f"in its observation spec (like torchrl_shac's WarpEnv); this env's observation keys are "
                f"{list(observation_spec.keys())}."
            )
        params_spec = observation_spec[self.params_key]
        self._check_names(list(params_spec.keys()))
        self._check_world_count(observation_spec.shape.numel())
        return observation_spec

    # ------------------------------------------------------------------ values
    def _grid_values(self, device: torch.device, dtype: torch.dtype) -> dict[str, torch.Tensor]:
        key = (device, dtype)
        if key not in self._grid_cache:
            self._grid_cache[key] = {
                name: v.to(device=device, dtype=dtype).repeat_interleave(self._repeats)
                for name, v in self.grid_points.items()
            }
        return self._grid_cache[key]

    def _new_values(self, batch: torch.Size, like: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        for name, value in self.fixed_values.items():
            ref = like[name]
            v = torch.as_tensor(value, dtype=ref.dtype, device=ref.device)
            try:
                out[name] = v.expand(batch).clone()
            except RuntimeError as err:
                raise ValueError(
                    f"fixed[{name!r}] of shape {tuple(v.shape)} does not broadcast to the env's batch {tuple(batch)}."
                ) from err
        if self.grid_axes:
            self._check_world_count(batch.numel())
            for name in self.grid_axes:
                ref = like[name]
                out[name] = self._grid_values(ref.device, ref.dtype)[name].reshape(batch)
        if self.ranges:
            first = like[next(iter(self.ranges))]
            gen = self._get_generator(first.device)
            for name, (lo, hi) in self.ranges.items():
                ref = like[name]
                u = torch.rand(batch, generator=gen, device=gen.device, dtype=torch.float64)
                if name in self.log_uniform:
                    v = torch.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * u)
                else:
                    v = lo + (hi - lo) * u
                out[name] = v.clamp(lo, hi).to(device=ref.device, dtype=ref.dtype)
        return out

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        params = tensordict_reset.get(self.params_key, None)
        if params is None:
            raise ValueError(
                f"PhysicsVariation: the env's reset output has no {self.params_key!r} entry; it needs an env that "
                f"carries per-world physics parameters under ({self.params_key!r}, name), like torchrl_shac's WarpEnv."
            )
        self._check_names(list(params.keys()))
        batch = tensordict_reset.batch_size
        current = {name: params.get(name) for name in self.names}
        for name, ref in current.items():
            if ref.shape != batch:
                raise ValueError(
                    f"({self.params_key!r}, {name!r}) has shape {tuple(ref.shape)}; PhysicsVariation expects one "
                    f"value per world, i.e. the batch shape {tuple(batch)}."
                )
        values = self._new_values(batch, current)
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(*batch, -1).any(-1) if mask.ndim > len(batch) else mask.reshape(batch)
            if bool(mask.all()):
                mask = None
        for name, value in values.items():
            if mask is not None:
                old = tensordict.get((self.params_key, name), None)
                if old is None:
                    old = current[name]
                value = torch.where(mask.to(value.device), value, old.to(value))
            tensordict_reset.set((self.params_key, name), value)
        return tensordict_reset

    def __repr__(self) -> str:
        parts = []
        if self.fixed_values:
            shown = {k: (v if isinstance(v, float) else "tensor") for k, v in self.fixed_values.items()}
            parts.append(f"fixed={shown}")
        if self.grid_axes:
            parts.append(f"grid={self.grid_axes}, repeats={self._repeats}")
        if self.ranges:
            parts.append(f"ranges={self.ranges}")
            if self.log_uniform:
                parts.append(f"log_uniform={sorted(self.log_uniform)}")
        return f"{type(self).__name__}({', '.join(parts)})"
