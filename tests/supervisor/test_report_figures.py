"""The report's figures say what they show: one depth scale in metres with a colourbar, error maps that
are the errors, uncertainty only on the object, the chosen candidate marked, frusta where the cameras
are and equal axes; index.html links what exists and masks secrets."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from matplotlib.image import AxesImage

from nbs_edge.config import load_config
from nbs_edge.geometry import look_at
from nbs_edge.supervisor import figures
from nbs_edge.supervisor.report import report_html, write_report
from nbs_edge.supervisor.session import SessionPaths


def _rows(rng, n=3):
    rows = []
    for i in range(n):
        truth = rng.uniform(0.4, 0.9, (12, 16)).astype(np.float32)
        truth[0, :4] = 0  # no reading
        render = truth + rng.normal(0, 0.01, truth.shape).astype(np.float32)
        rgb = rng.random((12, 16, 3))
        rows.append(figures.RenderRow(f"v{i}", np.clip(rgb + 0.1, 0, 1), rgb, render, truth, 20.0 + i))
    return rows


def _images(fig, kind_cmap):
    return [im for ax in fig.axes for im in ax.get_images() if isinstance(im, AxesImage)
            and im.get_cmap().name == kind_cmap]


def test_depth_panels_share_one_scale_in_metres_with_a_colourbar():
    rng = np.random.default_rng(0)
    rows = _rows(rng)
    fig = figures.renders_vs_truth_figure(rows)
    depth = _images(fig, figures.DEPTH_CMAP)
    assert len(depth) == 2 * len(rows)
    clims = {im.get_clim() for im in depth}
    assert len(clims) == 1  # render and truth, every row: one scale
    valid = np.concatenate([np.r_[r.truth_depth[r.truth_depth > 0], r.render_depth[r.truth_depth > 0]] for r in rows])
    assert np.allclose(next(iter(clims)), np.percentile(valid, [1, 99]), atol=1e-6)
    labels = [ax.get_xlabel() for ax in fig.axes]  # horizontal colourbars carry their label on x
    assert "depth (m)" in labels and "|depth error| (m)" in labels and "mean |RGB error| (0..1)" in labels
    titles = [ax.get_title() for ax in fig.axes]
    assert {"render", "ground truth", "depth: render (m)", "depth: truth (m)", "depth error (m)"} <= set(titles)
    ylabels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]
    assert all(f"PSNR {r.psnr:.2f} dB" in y for r, y in zip(rows, ylabels, strict=True))


def test_error_maps_are_the_errors():
    a, b = np.zeros((2, 2, 3)), np.full((2, 2, 3), 0.25)
    assert np.allclose(figures.color_error(a, b), 0.25)
    render = np.array([[1.0, 2.0], [3.0, 4.0]])
    truth = np.array([[1.5, 0.0], [2.0, 4.0]])
    err = figures.depth_error(render, truth)
    assert err[0, 0] == 0.5 and math.isnan(err[0, 1]) and err[1, 0] == 1.0 and err[1, 1] == 0.0


def test_uncertainty_is_drawn_on_the_object_only_with_its_colourbar():
    rng = np.random.default_rng(1)
    mask = np.zeros((10, 12), bool)
    mask[3:7, 4:9] = True
    u = rng.uniform(1.0, 100.0, mask.shape)
    u[~mask] = 1e6  # the table: far more uncertain; must not set the scale
    row = figures.UncertaintyRow("v", rng.random((10, 12, 3)), u, mask)
    on = figures.log_uncertainty(u, mask)
    assert np.isnan(on[~mask]).all() and np.allclose(on[mask], np.log10(u[mask]))
    fig = figures.uncertainty_figure([row])
    ims = _images(fig, figures.UNCERTAINTY_CMAP)
    lo, hi = ims[0].get_clim()
    assert np.isclose(lo, np.percentile(np.log10(u[mask]), 2)) and np.isclose(hi, np.percentile(np.log10(u[mask]), 98))
    assert any("log10 FisherRF uncertainty" in ax.get_xlabel() for ax in fig.axes)


def test_the_scores_chart_marks_the_candidate_taken():
    rec = SimpleNamespace(round=0, strategy="fisher", scores=[3.0, float("nan"), 5.0, 1.0], chosen=2, view_name="nbv-1")
    fig = figures.selection_scores_figure([rec], {"nbv-1": np.zeros((4, 5, 3))})
    bars = fig.axes[0].patches
    assert [round(b.get_height(), 6) for b in bars] == [3.0, 5.0, 1.0]  # the unscored one has no bar
    red = [b for b in bars if b.get_facecolor()[:3] == (0.8392156862745098, 0.15294117647058825, 0.1568627450980392)]
    assert len(red) == 1 and red[0].get_height() == 5.0
    assert "candidate 2 taken" in fig.axes[0].get_title()


def test_frusta_are_where_the_cameras_look_and_the_axes_are_equal():
    T = look_at([1.0, 0.5, 0.8], [0.5, 0.0, 0.1])
    seg = figures.frustum_segments(T, 1.0, 0.8, 0.2)
    assert seg.shape == (8, 2, 3)
    assert np.allclose(seg[:4, 0], T[:3, 3])  # four edges from the camera centre
    corners = seg[:4, 1]
    centre = corners.mean(axis=0)
    assert np.allclose(centre, T[:3, 3] + 0.2 * T[:3, 2])  # the image centre, 0.2 m along the optical axis
    fig = figures.views_on_sphere_figure([0.5, 0, 0.1], [T], [look_at([0.2, -0.6, 0.5], [0.5, 0, 0.1])],
                                         np.array([[0.0, 0.0, 1.2]]))
    ax = fig.axes[0]
    spans = [np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())]
    assert np.allclose(spans, spans[0])


def test_index_html_links_existing_figures_and_masks_secrets(tmp_path):
    paths = SessionPaths(tmp_path)
    paths.make()
    (paths.report / "renders_vs_gt.png").write_bytes(b"png")
    cfg = load_config(None, {"arm": {"password": "s3cret-value", "username": "admin"}})
    html_path = write_report(paths, {"psnr": 21.25, "views": 10, "d_abs": float("nan"), "new_metric": 0.5}, cfg)
    text = html_path.read_text()
    assert 'src="renders_vs_gt.png"' in text and "turntable.gif" not in text  # only what exists
    assert "21.25 dB" in text and "new_metric" in text  # a metric added later shows too
    assert "s3cret-value" not in text and "**********" in text
    assert "<script" not in report_html({}, cfg, [], "t")
