"""The Segment tab's number inputs offer the range the engine accepts: every shown parameter has declared
bounds, the engine takes the inputs' closed ends and refuses a step beyond them."""

from __future__ import annotations

import dataclasses

import pytest

from workbench.app.panels.segment import PARAMS, input_bounds
from workbench.errors import InputError
from workbench.segmentation.params import preset_params


@pytest.mark.parametrize("spec", PARAMS, ids=[s.name for s in PARAMS])
def test_inputs_offer_what_the_engine_accepts(spec):
    p = preset_params("validated")
    lo, hi, rule = input_bounds(p, spec.name)
    assert rule, f"{spec.name} declares no bounds"
    meta = next(f.metadata for f in dataclasses.fields(p) if f.name == spec.name)
    kind = type(getattr(p, spec.name))
    for end, closed, beyond in ((lo, "ge" in meta, -1), (hi, "le" in meta, +1)):
        if end is None:
            continue
        if closed:
            # the end itself is accepted (alone it may break a rule between fields: then only that rule)
            try:
                dataclasses.replace(p, **{spec.name: kind(end)})
            except InputError as e:
                assert e.source != spec.name or "blend" in str(e), str(e)
        with pytest.raises(InputError) as err:
            dataclasses.replace(p, **{spec.name: kind(end + beyond * (1 if kind is int else 1e-6))})
        assert spec.name in (err.value.source or "") or spec.name in str(err.value)


def test_unknown_field_has_no_bounds():
    assert input_bounds(preset_params("validated"), "no_such_field") == (None, None, "")
