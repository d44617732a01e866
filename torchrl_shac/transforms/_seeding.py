"""The seedable generator that the package's random transforms own (TorchRL does not seed transforms)."""

from __future__ import annotations

import torch

from torchrl_shac._validation import is_integral

__all__ = ["OwnGenerator", "own_generator_transforms"]


def own_generator_transforms(env) -> list[OwnGenerator]:
    """The transforms of ``env`` (a ``TransformedEnv``, ``Compose`` included, or nested
    ``TransformedEnv``s) that draw from their own generator, outermost first: what a trainer must
    save and restore besides torch's and the env's generators to replay a window exactly."""
    from torchrl.envs.transforms import Compose

    found: list[OwnGenerator] = []
    while env is not None and hasattr(env, "transform"):
        stack = [env.transform]
        while stack:
            t = stack.pop(0)
            if isinstance(t, Compose):
                stack[:0] = list(t.transforms)
            elif isinstance(t, OwnGenerator):
                found.append(t)
        env = getattr(env, "base_env", None)
    return found


class OwnGenerator:
    """Mixin: a transform's own ``torch.Generator``, seeded from ``seed`` or given by the user.

    Our own generator follows the env's device (a device change restarts it from the seed); a user
    generator is used as given, and re-seeded only by :meth:`set_seed`.
    """

    def _init_generator(self, generator: torch.Generator | None, seed: int | None) -> None:
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got {type(generator).__name__}.")
        self._user_generator = generator is not None
        self._generator = generator
        if generator is not None and seed is None:
            self._seed = None  # a user generator is used in the state it comes in
        else:
            self.set_seed(seed)

    @property
    def seed(self) -> int | None:
        """The seed the generator was last (re)started with (``None``: a user generator, never re-seeded)."""
        return self._seed

    @property
    def generator(self) -> torch.Generator | None:
        """The generator draws come from (``None`` until the first draw, if owned)."""
        return self._generator

    def set_seed(self, seed: int | None = None) -> int:
        """Restart the stream from ``seed`` (``None``: draw one from torch's default RNG).

        Returns:
            the seed used.
        """
        if seed is None:
            seed = int(torch.randint(0, 2**62, (1,)).item())
        if not is_integral(seed):
            raise TypeError(f"seed must be an int or None, got {seed!r}.")
        self._seed = int(seed)
        if self._generator is not None:
            self._generator.manual_seed(self._seed)
        return self._seed

    def _generator_state(self) -> torch.Tensor | None:
        """The generator's state (``None`` before its first draw: it then starts from the seed)."""
        return None if self._generator is None else self._generator.get_state()

    def _set_generator_state(self, state: torch.Tensor | None) -> None:
        """Restore :meth:`_generator_state` (``None``: back to the start of the seed's stream)."""
        if state is None:
            if self._user_generator:
                raise RuntimeError("cannot rewind a user generator to before its first draw")
            self._generator = None
        else:
            if self._generator is None:  # e.g. a resumed run: create it where the env lives
                parent = getattr(self, "parent", None)
                device = getattr(parent, "device", None) or torch.device("cpu")
                self._generator = torch.Generator(device=device)
            self._generator.set_state(state.cpu())

    def clone(self):
        """``Transform.clone``, except that our own generator is not shared with the original (the
        copy restarts from the seed on its first draw); a user generator stays shared."""
        copy = super().clone()
        if not copy._user_generator:
            copy._generator = None
        return copy

    def _get_generator(self, device: torch.device) -> torch.Generator:
        gen = self._generator
        if gen is None or (not self._user_generator and gen.device != device):
            gen = torch.Generator(device=device)
            gen.manual_seed(self._seed)
            self._generator = gen
        return gen
