"""Baseline: plain intensity-based atlas registration between two subjects (a check of the cohort's difficulty).

One subject's image is registered to another's with SimpleITK (a centred rigid+scale start from the image
moments, an affine stage, then a B-spline stage, all with Mattes mutual information), and the source's
tongue label is carried over with nearest-neighbour interpolation. If this alone reached the Dice of the
thesis' interactive method (about 90 %), the cohort would be too easy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from workbench.imaging.sitk import to_sitk
from workbench.imaging.volume import Volume, dice


@dataclass(frozen=True)
class AtlasResult:
    """Warped source label (uint8 volume on the target grid) and its Dice with the target's label (0..1)."""

    warped_labels: Volume
    dice: float
    affine_dice: float
    identity_dice: float


def register_labels(source_image: Volume, source_labels: Volume, target_image: Volume,
                    target_labels: Volume | None = None, *, bspline_mesh: int = 5,
                    iterations: int = 60, sampling: float = 0.1, seed: int = 1) -> AtlasResult:
    """Registers ``source_image`` to ``target_image`` (affine, then B-spline with ``bspline_mesh`` control
    cells per axis; Mattes MI with ``sampling`` of the voxels, drawn with ``seed``; SimpleITK reads a seed
    of 0 as "from the wall clock") and warps ``source_labels`` (nearest neighbour)."""
    fixed = to_sitk(target_image)
    moving = to_sitk(source_image)
    labels = to_sitk(source_labels, np.uint8)

    def method() -> sitk.ImageRegistrationMethod:
        r = sitk.ImageRegistrationMethod()
        r.SetMetricAsMattesMutualInformation(numberOfHistogramBins=48)
        r.SetMetricSamplingStrategy(r.RANDOM)
        r.SetMetricSamplingPercentage(sampling, seed)
        r.SetInterpolator(sitk.sitkLinear)
        r.SetShrinkFactorsPerLevel([4, 2, 1])
        r.SetSmoothingSigmasPerLevel([2.0, 1.0, 0.0])
        r.SmoothingSigmasAreSpecifiedInPhysicalUnitsOff()
        return r

    init = sitk.CenteredTransformInitializer(fixed, moving, sitk.AffineTransform(3),
                                             sitk.CenteredTransformInitializerFilter.MOMENTS)
    reg = method()
    reg.SetOptimizerAsRegularStepGradientDescent(learningRate=1.0, minStep=1e-4, numberOfIterations=iterations,
                                                 relaxationFactor=0.6, gradientMagnitudeTolerance=1e-8)
    reg.SetOptimizerScalesFromPhysicalShift()
    reg.SetInitialTransform(init, inPlace=False)
    affine = reg.Execute(fixed, moving)

    bs = sitk.BSplineTransformInitializer(fixed, [bspline_mesh] * 3)
    reg2 = method()
    reg2.SetShrinkFactorsPerLevel([2, 1])
    reg2.SetSmoothingSigmasPerLevel([1.0, 0.0])
    reg2.SetOptimizerAsLBFGSB(gradientConvergenceTolerance=1e-5, numberOfIterations=iterations,
                              maximumNumberOfCorrections=5, maximumNumberOfFunctionEvaluations=2 * iterations)
    reg2.SetMovingInitialTransform(affine)
    reg2.SetInitialTransform(bs, inPlace=True)
    reg2.Execute(fixed, moving)
    total = sitk.CompositeTransform([affine, bs])

    def warp(tf: sitk.Transform) -> np.ndarray:
        out = sitk.Resample(labels, fixed, tf, sitk.sitkNearestNeighbor, 0, sitk.sitkUInt8)
        return np.transpose(sitk.GetArrayFromImage(out), (2, 1, 0)).astype(np.uint8)

    warped = warp(total)
    warped_affine = warp(affine)
    warped_identity = warp(sitk.Transform(3, sitk.sitkIdentity))
    vol = Volume(warped, target_image.affine.copy(), {"kind": "labels", "source_format": "atlas"})
    ref = None if target_labels is None else target_labels.data
    scores = [float("nan") if ref is None else dice(w, ref) for w in (warped, warped_affine, warped_identity)]
    return AtlasResult(vol, *scores)
