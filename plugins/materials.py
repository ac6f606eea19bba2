"""Built-in material models for the FE core (registry extension point ``material_models``)."""

from __future__ import annotations

from typing import Any

from workbench.fem.materials import MooneyRivlin, NeoHookean


class _MooneyRivlinModel:
    name = "mooney_rivlin"

    def create(self, **parameters: Any) -> MooneyRivlin:
        """``MooneyRivlin(c10=1037, c01=0, c11=0, c20=486, c02=0, kappa=None, bulk="quadratic", ...)`` (Pa)."""
        return MooneyRivlin(**parameters)


class _NeoHookeanModel:
    name = "neo_hookean"

    def create(self, **parameters: Any) -> MooneyRivlin:
        """``NeoHookean(shear_modulus, bulk_modulus, bulk="quadratic")`` (Pa)."""
        return NeoHookean(**parameters)


MOONEY_RIVLIN = _MooneyRivlinModel()
NEO_HOOKEAN = _NeoHookeanModel()
