"""Pydantic parameter models of the run kinds (extra fields are rejected; ranges are checked)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Activation = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")]


class _Params(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SelftestParams(_Params):
    """Diagnostic kind: ``terms`` terms of sum 1/k^2 in ``steps`` chunks."""

    terms: int = Field(100_000, ge=1, le=10_000_000)
    steps: int = Field(10, ge=1, le=1000)
    step_delay_s: float = Field(0.0, ge=0, le=10, allow_inf_nan=False, description="sleep after each step, s")
    fail_at_step: int | None = Field(None, ge=0, description="raise an error at this step (tests the error path)")
    write_artifact: bool = True


class AreaFunction(_Params):
    """A tube of sections from the glottis (first) to the lips (last)."""

    areas_cm2: list[PosFloat] = Field(..., min_length=2, max_length=1000, description="section areas, cm^2")
    lengths_cm: list[PosFloat] | None = Field(None, description="section lengths, cm (default: equal sections)")
    total_length_cm: PosFloat = Field(17.5, le=40, description="tract length when lengths_cm is not given, cm")

    @model_validator(mode="after")
    def _same_length(self) -> AreaFunction:
        if self.lengths_cm is not None and len(self.lengths_cm) != len(self.areas_cm2):
            raise ValueError(
                f"lengths_cm has {len(self.lengths_cm)} entries but areas_cm2 has {len(self.areas_cm2)}"
            )
        return self


class _AcousticSource(_Params):
    area_function: AreaFunction | None = None
    vowel: Name | None = Field(None, description="a built-in area function by name ('a', 'i', 'u')")
    n_sections: int = Field(44, ge=2, le=400, description="sections of a built-in vowel's area function")

    @model_validator(mode="after")
    def _one_source(self) -> _AcousticSource:
        if (self.area_function is None) == (self.vowel is None):
            raise ValueError("give exactly one of area_function or vowel")
        return self


class AcousticResonancesParams(_AcousticSource):
    n_formants: int = Field(4, ge=1, le=10)
    max_frequency_hz: float = Field(5000.0, gt=100, le=20000, allow_inf_nan=False)


class AcousticSynthParams(_AcousticSource):
    duration_s: float = Field(0.5, gt=0, le=5, allow_inf_nan=False)
    sample_rate_hz: int = Field(44100, ge=8000, le=96000)
    tension_q: float = Field(0.6, ge=0.2, le=3.0, allow_inf_nan=False,
                             description="two-mass glottis tension factor (f0 about linear in q; 0.6 ~ 110 Hz)")
    lung_pressure_pa: float = Field(500.0, ge=100, le=3000, allow_inf_nan=False,
                                    description="subglottal pressure, Pa (500: conversational modal voice, as "
                                                "the two-mass glottis' default)")
    n_formants: int = Field(4, ge=1, le=6)


class HelmholtzParams(_AcousticSource):
    """3D Helmholtz resonances of an area function's swept tube, or of a built-in airway: swept along its own
    centre line (``mesh="swept"``) or its air volume meshed with tetrahedra (``mesh="volume"``)."""

    airway: Literal["default", "model"] | None = Field(
        None, description="a built-in airway surface instead of area_function / vowel: 'default' or 'model' "
                          "(fitted to the generic tongue-jaw model)")
    mesh: Literal["swept", "volume"] = Field("swept", description="'volume' needs an airway")
    n_modes: int = Field(4, ge=1, le=20)
    layers_per_cm: float = Field(2.0, ge=0.5, le=10, allow_inf_nan=False, description="mesh layers along the tract")
    n_rings: int = Field(3, ge=1, le=8, description="mesh rings across a section")
    h_mm: float = Field(3.0, ge=1.0, le=10.0, allow_inf_nan=False, description="tetrahedron size of the air volume, mm")
    glottis: Literal["closed", "absorbing"] | None = Field(
        None, description="glottis condition (default: closed for a swept tube, absorbing for an air volume)")

    @model_validator(mode="after")
    def _one_source(self) -> HelmholtzParams:
        given = [n for n in ("area_function", "vowel", "airway") if getattr(self, n) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of area_function, vowel or airway"
                             + (f" (got {', '.join(given)})" if given else ""))
        if self.mesh == "volume" and self.airway is None:
            raise ValueError("mesh 'volume' meshes an airway surface's air: give airway ('default' or 'model')")
        if self.mesh == "volume" and self.n_modes < 3:
            raise ValueError("mesh 'volume' needs n_modes >= 3 (its SR scaling matches the three lowest resonances)")
        return self


class ForwardParams(_Params):
    model: Literal["generic"] = Field("generic", description="the built-in generic tongue-jaw-hyoid model")
    bones: Literal["coupled", "fixed"] = "coupled"
    muscles: Literal["fibres", "continuum"] = "fibres"
    activations: dict[Name, Activation] = Field(
        default_factory=dict, max_length=200, description="control (exciter or jaw muscle) -> activation 0..1")
    duration_s: float = Field(0.1, gt=0, le=2, allow_inf_nan=False)
    step_s: float = Field(0.01, ge=1e-3, le=0.05, allow_inf_nan=False)

    @model_validator(mode="after")
    def _steps(self) -> ForwardParams:
        if self.duration_s / self.step_s > 2000:
            raise ValueError("more than 2000 steps; use a larger step_s or a shorter duration_s")
        return self


class InverseParams(_Params):
    """The built-in synthetic case: a known activation pattern is forward-simulated on the generic model,
    its motion sampled (with noise), and the inverse solver recovers the activations from it."""

    target: Literal["synthetic"] = "synthetic"
    alpha: float = Field(1e-3, ge=0, le=10, allow_inf_nan=False, description="weight of |a|^2")
    beta: float = Field(1e-3, ge=0, le=10, allow_inf_nan=False, description="weight of |a - a_prev|^2")
    noise_mm: float = Field(0.2, ge=0, le=5, allow_inf_nan=False)
    n_markers: int = Field(32, ge=3, le=128)
    step_s: float = Field(0.01, ge=0.002, le=0.05, allow_inf_nan=False)
    n_frames: int = Field(26, ge=3, le=26, description="image frames of the synthetic utterance (TR 36 ms)")
    iterations: int = Field(3, ge=1, le=10, description="QP / relinearisation rounds per step")
    seed: int = Field(0, ge=0, le=2**31 - 1)


class SegmentationProtocolParams(_Params):
    """The evaluation protocol (every within-group pair of a cohort) on a cohort folder of the data folder
    (``cohorts/<name>``) or on a phantom cohort generated for the run (``cohort="phantom"``)."""

    cohort: Name = "phantom"
    n_subjects: int = Field(4, ge=2, le=18, description="phantom subjects to generate (cohort='phantom')")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    quick: bool = Field(True, description="at most 3 subjects per group")
    sweep: bool = Field(False, description="also the parameter sensitivity sweep")
    budget: int = Field(3, ge=0, le=50, description="simulated expert clicks per registration")
    n_vertices: int = Field(642, ge=42, le=20_000)
    max_iterations: int = Field(150, ge=1, le=2000, description="per automatic stage (init, deform)")
    prior_scope: Literal["cohort", "group"] = Field(
        "cohort", description="whose surfaces and images train each run's prior: every other subject of the cohort "
                              "(template sized by the source's group) or the group's other members only")


class EngineOverrides(_Params):
    """Engine parameters a registration may change (the protocol's sensitivity sweep)."""

    clusters: int | None = Field(None, ge=1, le=5000)
    radius_mm: float | None = Field(None, gt=0, le=100, allow_inf_nan=False)
    search_range: int | None = Field(None, ge=1, le=50)
    alpha_e: float | None = Field(None, ge=0, le=10, allow_inf_nan=False)


class SegmentationRegistrationParams(_Params):
    """One registration of the protocol: ``source`` onto ``target``, both subjects of the cohort
    ``<data folder>/cohorts/<cohort>`` (batch many of them to spread a protocol over an executor)."""

    cohort: Name
    source: Name = Field(..., description="subject id of the source (e.g. 'M01')")
    target: Name = Field(..., description="subject id of the target")
    budget: int = Field(3, ge=0, le=50, description="simulated expert clicks")
    n_vertices: int = Field(642, ge=42, le=20_000)
    max_iterations: int = Field(150, ge=1, le=2000, description="per automatic stage (init, deform)")
    engine: EngineOverrides = Field(default_factory=lambda: EngineOverrides.model_validate({}))
    prealign: Literal["none", "translation", "rigid", "similarity", "global"] | None = Field(
        None, description="the prealignment before initialisation (default: the protocol's)")
    tag: Annotated[str, Field(max_length=64)] = "main"

    @model_validator(mode="after")
    def _distinct(self) -> SegmentationRegistrationParams:
        if self.source == self.target:
            raise ValueError("source and target must be different subjects")
        return self
