"""SAM2 encoder/decoder through onnxruntime with a tiny colour-similarity pair of the real signatures."""

from __future__ import annotations

import numpy as np
import pytest
from priors_fixtures import export_sam2

from nbs_edge.config import MaskConfig
from nbs_edge.geometry import PinholeCamera
from nbs_edge.priors.masks import make_mask_generator, mask_iou, mask_nms
from nbs_edge.priors.onnx_model import ModelFileError
from nbs_edge.priors.sam2_onnx import Sam2AutoMaskGenerator, Sam2Onnx, point_grid, stability_score
from nbs_edge.priors.views import PriorView

H, W = 48, 64


def rect_scene() -> tuple[np.ndarray, list[np.ndarray]]:
    rgb = np.full((H, W, 3), 128, np.uint8)
    regions = []
    for (y0, y1, x0, x1), c in (((4, 20, 4, 28), (255, 0, 0)), ((26, 44, 8, 30), (0, 255, 0)),
                                ((10, 40, 38, 60), (0, 0, 255))):
        rgb[y0:y1, x0:x1] = c
        m = np.zeros((H, W), bool)
        m[y0:y1, x0:x1] = True
        regions.append(m)
    regions.insert(0, ~np.any(regions, axis=0))  # the grey background
    return rgb, regions


def view(rgb: np.ndarray) -> PriorView:
    return PriorView(rgb, np.zeros(rgb.shape[:2], np.float32), PinholeCamera.from_fov(W, H, 60))


def cfg_for(files, **kw) -> MaskConfig:
    return MaskConfig(type="sam2", encoder_path=str(files[0]), decoder_path=str(files[1]), **kw)


def test_point_prompt_segments_the_region_under_the_point(sam2_files):
    sam = Sam2Onnx(cfg_for(sam2_files))
    rgb, regions = rect_scene()
    emb = sam.encode(rgb)
    assert emb.features["image_embed"].shape == (1, 256, 64, 64)
    logits, iou = sam.decode(emb, np.array([[[16.0, 12.0]], [[48.0, 25.0]]]), np.ones((2, 1)))
    assert logits.shape == (2, 3, 256, 256) and iou.shape == (2, 3)
    masks = sam.upsample(logits[:, 0], (H, W))
    assert mask_iou(np.stack([masks[0], regions[1]]))[0, 1] > 0.9
    assert mask_iou(np.stack([masks[1], regions[3]]))[0, 1] > 0.9


def test_automatic_mode_finds_every_region_once(sam2_files):
    gen = Sam2AutoMaskGenerator(cfg_for(sam2_files, points_per_side=12, points_per_batch=20))
    rgb, regions = rect_scene()
    masks = gen.generate(view(rgb))
    assert masks.shape[1:] == (H, W) and masks.dtype == bool
    iou = mask_iou(np.concatenate([masks, np.stack(regions)]))[: len(masks), len(masks):]
    assert len(masks) == 4, iou  # NMS removed the duplicates of 144 prompts x 2 kept variants
    assert np.all(iou.max(axis=0) > 0.9)
    areas = masks.sum(axis=(1, 2))
    assert np.all(np.diff(areas) <= 0)  # alignment order: large first, small later (wins)


def test_filters_drop_low_iou_and_unstable_candidates(sam2_files):
    rgb, _ = rect_scene()
    gen = Sam2AutoMaskGenerator(cfg_for(sam2_files, points_per_side=6, pred_iou_thresh=0.0,
                                        stability_score_thresh=0.0))
    logits, iou, stab = gen.candidates(gen.model.encode(rgb))
    assert len(iou) == 6 * 6 * 3 and set(np.round(iou.astype(float), 2).tolist()) == {0.99, 0.98, 0.5}
    gen.cfg.pred_iou_thresh = 0.95
    _, iou2, _ = gen.candidates(gen.model.encode(rgb))
    assert len(iou2) == 6 * 6 * 2
    gen.cfg.stability_score_thresh = 0.9
    gen.cfg.stability_offset = 150.0  # the tiny model's logits are 100 * (thr - d^2): a wide band is unstable
    logits3, _, stab3 = gen.candidates(gen.model.encode(rgb))
    assert 0 < len(stab3) < 6 * 6 * 2 and np.all(stab3 >= 0.9)
    np.testing.assert_allclose(stab3, stability_score(logits3, 150.0))


def test_stability_score_and_grid_by_hand():
    lg = np.full((1, 10, 10), -5.0)
    lg[0, 2:6, 2:6] = 5.0  # 16 px clearly in
    lg[0, 6, 2:6] = 0.5  # 4 px between -1 and +1
    assert stability_score(lg, 1.0)[0] == pytest.approx(16 / 20)
    g = point_grid(4, (40, 80))
    assert g.shape == (16, 2) and g[0].tolist() == [10.0, 5.0] and g[-1].tolist() == [70.0, 35.0]


def test_mask_nms_against_brute_force():
    rng = np.random.default_rng(0)
    masks = np.zeros((30, 20, 20), bool)
    for i in range(30):
        y, x = rng.integers(0, 12, 2)
        masks[i, y:y + rng.integers(4, 9), x:x + rng.integers(4, 9)] = True
    scores = rng.random(30)
    keep = mask_nms(masks, scores, 0.5)

    def iou(a, b):
        return (a & b).sum() / max((a | b).sum(), 1)

    ref = []
    for i in np.argsort(-scores):
        if all(iou(masks[i], masks[j]) <= 0.5 for j in ref):
            ref.append(i)
    assert keep.tolist() == ref


def test_wrong_encoder_or_decoder_signature_is_refused_at_start_up(tmp_path, sam2_files):
    enc_bad, _ = export_sam2(tmp_path, embed_channels=128)
    with pytest.raises(ModelFileError) as exc:
        Sam2Onnx(MaskConfig(type="sam2", encoder_path=str(enc_bad), decoder_path=str(sam2_files[1])))
    assert str(enc_bad) in str(exc.value) and "image_embed [1, 256, 64, 64]" in str(exc.value)
    sub = tmp_path / "nohas"
    sub.mkdir()
    _, dec_bad = export_sam2(sub, drop_has_mask=True)
    with pytest.raises(ModelFileError, match="has_mask_input"):
        Sam2Onnx(MaskConfig(type="sam2", encoder_path=str(sam2_files[0]), decoder_path=str(dec_bad)))
    with pytest.raises(ModelFileError, match="does not exist"):
        make_mask_generator(MaskConfig(type="sam2", encoder_path=str(tmp_path / "x.onnx"),
                                       decoder_path=str(sam2_files[1])))
