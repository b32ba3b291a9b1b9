"""Depth priors for few-shot splats: monocular depth, masks, per-mask alignment, lifting, normals.

Knows nothing of devices or sims: it takes posed RGB-D views (``PriorView``) and arrays. Model
backends (onnxruntime) are opened and checked at construction.
"""

from nbs_edge.priors.alignment import (
    AffineFit,
    AlignmentReport,
    AlignmentResult,
    FitStatus,
    align_depth,
    fit_affine_groups,
    label_image,
)
from nbs_edge.priors.lifting import LiftedGaussians, lift_views
from nbs_edge.priors.masks import MaskGenerator, make_mask_generator
from nbs_edge.priors.mono_depth import FallbackMonoDepth, MonoDepth, OnnxMonoDepth, make_mono_depth
from nbs_edge.priors.normals import normals_from_depth
from nbs_edge.priors.onnx_model import ModelFileError
from nbs_edge.priors.pipeline import ObjectMasker, PriorPipeline, ViewPriors
from nbs_edge.priors.views import PriorView

__all__ = [
    "AffineFit",
    "AlignmentReport",
    "AlignmentResult",
    "FallbackMonoDepth",
    "FitStatus",
    "LiftedGaussians",
    "MaskGenerator",
    "ModelFileError",
    "MonoDepth",
    "ObjectMasker",
    "OnnxMonoDepth",
    "PriorPipeline",
    "PriorView",
    "ViewPriors",
    "align_depth",
    "fit_affine_groups",
    "label_image",
    "lift_views",
    "make_mask_generator",
    "make_mono_depth",
    "normals_from_depth",
]
