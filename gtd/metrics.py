"""GFIE's evaluation metrics (Hu et al., CVPR 2023), as the paper reports them; pure numpy.

Per sample, with the predicted ``h x w`` heatmap (64 x 64 in GFIE), the full-resolution
``W x H`` of the depth map and the ground truth of the annotation row:

- 2D distance: first row-major maximum of the heatmap at ``(col / w, row / h)`` (no half-cell
  offset), Euclidean distance to ``(gaze_u / W, gaze_v / H)`` (:func:`dist_2d`).
- AUC: a one-pixel ground-truth map at ``(min(int(u W), W - 1), min(int(v H), H - 1))``, the
  heatmap resized to ``W x H`` with PIL's NEAREST filter, sklearn's ROC AUC of the two
  flattened maps (:func:`auc_naive` does exactly that; :func:`auc` gets the same number
  about a thousand times faster).
- 3D distance ``|P - gaze_XYZ|`` and angle error ``degrees(arccos(T . g_gt))`` with ``P`` and
  ``T`` the target and direction retrieved by :func:`gtd.retrieval.retrieve_target`
  (:func:`dist_3d`, :func:`angle_error_deg`, :func:`sample_metrics`).

Each is averaged over samples (:func:`summarize`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gtd.retrieval import argmax_2d, check_heatmap, retrieve_target

METRIC_KEYS = ("dist_3d", "angle_deg", "auc", "dist_2d")


def _check_uv(target_uv: np.ndarray) -> np.ndarray:
    uv = np.asarray(target_uv, dtype=np.float64).reshape(-1)
    if uv.size != 2 or not np.all(np.isfinite(uv)):
        raise ValueError(f"target_uv must be 2 finite numbers (u / W, v / H), got {uv.tolist()}")
    return uv


def dist_2d(heatmap: np.ndarray, target_uv: np.ndarray) -> float:
    """GFIE's 2D distance: ``|argmax_2d(heatmap) - target_uv|`` in normalised image units.

    heatmap: (h, w) float; target_uv: (2,) ground truth ``(gaze_u / W, gaze_v / H)`` in [0, 1].
    """
    return float(np.linalg.norm(argmax_2d(heatmap) - _check_uv(target_uv)))


def pil_nearest_index(n_src: int, n_dst: int) -> np.ndarray:
    """Source index of each destination pixel when PIL resizes ``n_src`` -> ``n_dst`` with NEAREST.

    Pillow's ``Image.resize(..., resample=NEAREST)`` over the whole image scales with step
    ``a = n_src / n_dst`` and tabulates the source position incrementally in double precision,
    ``x_0 = a / 2``, ``x_{i+1} = x_i + a``, source index ``int(x_i)`` (libImaging's
    nearest-neighbour scaling). The accumulated sum is not always ``floor((i + 0.5) * a)``:
    for some sizes the two differ by one pixel, so this reproduces the accumulation
    (``np.cumsum`` adds sequentially, as the C loop does). Checked against Pillow for
    hundreds of size pairs in the tests. Returns (n_dst,) int64 in ``[0, n_src)``.
    """
    if n_src < 1 or n_dst < 1:
        raise ValueError(f"sizes must be >= 1, got n_src={n_src}, n_dst={n_dst}")
    if n_src == n_dst:  # PIL copies the image
        return np.arange(n_dst, dtype=np.int64)
    step = n_src / n_dst
    increments = np.full(n_dst, step)
    increments[0] = step * 0.5
    # The last position is n_src - step / 2, far inside the image: the clip never acts.
    return np.minimum(np.cumsum(increments).astype(np.int64), n_src - 1)


def _check_image_size(image_size: tuple[int, int]) -> tuple[int, int]:
    try:
        big_h, big_w = (int(s) for s in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (H, W), got {image_size!r}") from None
    if big_h < 1 or big_w < 1 or big_h * big_w < 2:
        raise ValueError(f"image_size (H, W) must hold at least 2 pixels, got {image_size!r}")
    return big_h, big_w


def _gt_pixel(target_uv: np.ndarray, big_h: int, big_w: int) -> tuple[int, int]:
    """GFIE's ground-truth pixel ``(x, y) = (min(int(u W), W - 1), min(int(v H), H - 1))``."""
    u, v = _check_uv(target_uv)
    x, y = min(int(u * big_w), big_w - 1), min(int(v * big_h), big_h - 1)
    if x < 0 or y < 0:
        raise ValueError(
            f"target_uv {[float(u), float(v)]} lies left of or above the image (normalised u, v must be >= 0)"
        )
    return x, y


def auc(heatmap: np.ndarray, target_uv: np.ndarray, image_size: tuple[int, int]) -> float:
    """GFIE's per-sample AUC, exactly :func:`auc_naive`'s number, without building the W x H maps.

    The protocol: the heatmap (as float32, PIL's mode ``"F"``) resized to ``W x H`` with PIL
    NEAREST, a one-pixel positive at ``(min(int(u W), W - 1), min(int(v H), H - 1))``,
    ``roc_auc_score`` over all ``W H`` pixels. With a single positive of score ``s`` and
    ``N = W H - 1`` negatives, the ROC AUC (ties given half credit, as sklearn's trapezoidal
    curve does) is
    ``(#{neg < s} + #{neg == s} / 2) / N``. Every full-resolution pixel copies one heatmap cell
    (:func:`pil_nearest_index` along each axis), so those counts are sums over cells of
    ``rows_covered * cols_covered``: exact integers, one division.

    Args:
        heatmap: (h, w) float32 or float64 (cast to float32 like PIL's ``"F"`` mode).
        target_uv: (2,) ground truth ``(gaze_u / W, gaze_v / H)``, normalised, >= 0 (u = 1 is
            the last column).
        image_size: ``(H, W)`` of the full-resolution image (the depth map's shape).

    Returns:
        AUC in [0, 1]; 0.5 for a constant heatmap.
    """
    hm = check_heatmap(heatmap).astype(np.float32)
    big_h, big_w = _check_image_size(image_size)
    x, y = _gt_pixel(target_uv, big_h, big_w)
    h, w = hm.shape
    rows, cols = pil_nearest_index(h, big_h), pil_nearest_index(w, big_w)
    weight = np.outer(np.bincount(rows, minlength=h), np.bincount(cols, minlength=w))  # (h, w) int64
    score = hm[rows[y], cols[x]]
    below = int(weight[hm < score].sum())
    ties = int(weight[hm == score].sum()) - 1  # the positive itself is not a negative
    return (below + 0.5 * ties) / (big_h * big_w - 1)


def auc_naive(heatmap: np.ndarray, target_uv: np.ndarray, image_size: tuple[int, int]) -> float:
    """GFIE's per-sample AUC computed literally: PIL NEAREST upsampling and sklearn's ROC AUC.

    Slow (a ROC over ``W H`` pixels, about 2 M at 1920 x 1080); the reference that :func:`auc`
    is tested and benchmarked against. Arguments as :func:`auc`. Needs scikit-learn.
    """
    from PIL import Image
    from sklearn.metrics import roc_auc_score

    hm = check_heatmap(heatmap).astype(np.float32)
    big_h, big_w = _check_image_size(image_size)
    x, y = _gt_pixel(target_uv, big_h, big_w)
    pred = np.asarray(Image.fromarray(hm).resize((big_w, big_h), resample=Image.NEAREST))
    gt = np.zeros((big_h, big_w), dtype=np.float64)
    gt[y, x] = 1.0
    return float(roc_auc_score(gt.flatten(), pred.flatten()))


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` (..., 3) scaled to unit length; zero rows stay zero."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def angle_error_deg(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Angle between gaze directions in degrees: ``degrees(arccos(clip(p . g, -1, 1)))``.

    pred, gt: (..., 3) broadcastable, any lengths (normalised here). A zero vector (GFIE's
    retrieved direction at an invalid depth pixel) stays zero and so gives 90 degrees, as
    GFIE's ``arccos(T . g)`` does. Returns (...) float64 in [0, 180].
    """
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.shape[-1:] != (3,) or g.shape[-1:] != (3,):
        raise ValueError(f"angle_error_deg expects (..., 3) vectors, got {p.shape} and {g.shape}")
    cos = np.sum(_unit(p) * _unit(g), axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def dist_3d(pred_xyz: np.ndarray, gt_xyz: np.ndarray) -> np.ndarray:
    """Euclidean distance between 3D points. pred_xyz, gt_xyz: (..., 3) metres -> (...) float64 metres."""
    p = np.asarray(pred_xyz, dtype=np.float64)
    g = np.asarray(gt_xyz, dtype=np.float64)
    if p.shape[-1:] != (3,) or g.shape[-1:] != (3,):
        raise ValueError(f"dist_3d expects (..., 3) points, got {p.shape} and {g.shape}")
    return np.linalg.norm(p - g, axis=-1)


def sample_metrics(
    heatmap: np.ndarray,
    depth: np.ndarray,
    intrinsics: np.ndarray,
    eye_xyz: np.ndarray,
    gaze_pred: np.ndarray,
    gaze_xyz: np.ndarray,
    gaze_uv: np.ndarray,
    with_auc: bool = True,
) -> dict[str, Any]:
    """All GFIE metrics of one sample, one row for :func:`summarize`.

    Args:
        heatmap: (h, w) predicted heatmap. depth: (H, W) full-resolution depth, metres (NaN
            invalid). intrinsics: (4,) ``[fx, fy, cx, cy]``. eye_xyz: (3,) ground-truth eye,
            metres. gaze_pred: (3,) predicted direction. gaze_xyz: (3,) ground-truth target,
            metres. gaze_uv: (2,) ground-truth target ``(gaze_u / W, gaze_v / H)``.
        with_auc: compute the AUC (the cheapest metric with :func:`auc`, but skippable).

    Returns:
        ``dist_3d`` (m), ``angle_deg``, ``dist_2d`` (floats), ``auc`` (float, only with
        ``with_auc``), and ``point`` (3,) / ``direction`` (3,) from the retrieval.
    """
    ret = retrieve_target(heatmap, depth, intrinsics, eye_xyz, gaze_pred)
    eye = np.asarray(eye_xyz, dtype=np.float64)
    target = np.asarray(gaze_xyz, dtype=np.float64)
    row: dict[str, Any] = {
        "dist_3d": float(dist_3d(ret["point"], target)),
        "angle_deg": float(angle_error_deg(ret["direction"], target - eye)),
        "dist_2d": dist_2d(heatmap, gaze_uv),
        "point": ret["point"],
        "direction": ret["direction"],
    }
    if with_auc:
        row["auc"] = auc(heatmap, gaze_uv, np.shape(depth))
    return row


def summarize(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Mean of each GFIE metric over samples, as the published tables report them.

    rows: one dict per sample with float entries among ``dist_3d`` (m), ``angle_deg``, ``auc``,
    ``dist_2d`` (other keys are ignored). A metric must be in every row or in none.
    Returns ``{metric: mean, ..., "n": number of samples}`` for the metrics present.
    """
    if not rows:
        raise ValueError("summarize needs at least one row of metrics")
    out: dict[str, float] = {}
    for key in METRIC_KEYS:
        have = sum(key in r for r in rows)
        if have == 0:
            continue
        if have != len(rows):
            raise ValueError(
                f"metric {key!r} is in {have} of {len(rows)} rows; give it for every sample or none"
            )
        out[key] = float(np.mean([float(r[key]) for r in rows]))
    out["n"] = len(rows)
    return out


# Defaults of the intervals ``gtd evaluate`` reports beside each mean.
CI_LEVEL, CI_RESAMPLES, CI_SEED = 0.95, 1000, 0


def cluster_bootstrap_means(values: np.ndarray, groups: np.ndarray, n_boot: int = CI_RESAMPLES,
                            seed: int = CI_SEED) -> np.ndarray | None:
    """Means of ``values`` over ``n_boot`` cluster-bootstrap resamples of ``groups``.

    One resample draws as many groups as there are, uniformly with replacement
    (``numpy.random.default_rng(seed).integers(0, G, size=(n_boot, G))``, the groups numbered in
    sorted order), and takes the mean of every row of the drawn groups (a group drawn twice
    counts twice). Rows of one group (the frames of one scene layout) are resampled together,
    so the spread reflects how much the mean depends on which layouts were drawn, not only on
    which rows.

    Args:
        values: (N,) float, one per row. groups: (N,) labels (any hashable numpy dtype).
        n_boot: number of resamples (>= 1). seed: seed of the draws.

    Returns:
        (n_boot,) float64, or None with fewer than two groups (nothing to resample).
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    g = np.asarray(groups).reshape(-1)
    if v.size != g.size:
        raise ValueError(f"values and groups must have the same length, got {v.size} and {g.size}")
    if v.size == 0:
        raise ValueError("cluster_bootstrap_means needs at least one row")
    if not np.all(np.isfinite(v)):
        raise ValueError("values must be finite")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    labels, inv = np.unique(g, return_inverse=True)
    n_g = len(labels)
    if n_g < 2:
        return None
    sums = np.bincount(inv, weights=v, minlength=n_g)  # (G,)
    counts = np.bincount(inv, minlength=n_g).astype(np.float64)
    draws = np.random.default_rng(seed).integers(0, n_g, size=(n_boot, n_g))
    times = np.zeros((n_boot, n_g))  # how often each group is drawn in each resample
    np.add.at(times, (np.repeat(np.arange(n_boot), n_g), draws.reshape(-1)), 1.0)
    return (times @ sums) / (times @ counts)


def cluster_bootstrap_ci(values: np.ndarray, groups: np.ndarray, n_boot: int = CI_RESAMPLES,
                         seed: int = CI_SEED, level: float = CI_LEVEL) -> tuple[float, float] | None:
    """Percentile interval of the mean of ``values`` by a cluster bootstrap over ``groups``.

    ``(lo, hi)``: the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles (numpy's linear
    interpolation) of :func:`cluster_bootstrap_means`; None with fewer than two groups (one
    layout says nothing about another). Deterministic for a given seed.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    means = cluster_bootstrap_means(values, groups, n_boot, seed)
    if means is None:
        return None
    lo, hi = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(lo), float(hi)


def summarize_with_ci(rows: list[dict[str, Any]], group_key: str = "scene_id",
                      keys: tuple[str, ...] = METRIC_KEYS, n_boot: int = CI_RESAMPLES,
                      seed: int = CI_SEED, level: float = CI_LEVEL) -> dict[str, Any]:
    """Beside each mean of ``keys`` present in the rows, its cluster-bootstrap interval by
    ``group_key`` (the scene: a synthgaze layout, a GFIE scene).

    Returns ``{key + "_ci": [lo, hi] or None, ..., "n_rows", "n_layouts", "ci_level",
    "ci_resamples", "ci_seed", "ci_by"}`` (the means themselves come from :func:`summarize`);
    rows without ``group_key`` give ``n_layouts`` None and no intervals.
    """
    if not rows:
        raise ValueError("summarize_with_ci needs at least one row of metrics")
    out: dict[str, Any] = {"n_rows": len(rows)}
    have_groups = all(group_key in r for r in rows)
    groups = np.array([r[group_key] for r in rows]) if have_groups else None
    out["n_layouts"] = len(np.unique(groups)) if groups is not None else None
    for key in keys:
        if not any(key in r for r in rows):
            continue
        if groups is None or not all(key in r for r in rows):
            out[f"{key}_ci"] = None
            continue
        ci = cluster_bootstrap_ci(np.array([float(r[key]) for r in rows]), groups, n_boot, seed, level)
        out[f"{key}_ci"] = None if ci is None else [ci[0], ci[1]]
    out.update(ci_level=level, ci_resamples=n_boot, ci_seed=seed, ci_by=group_key)
    return out


def paired_cluster_bootstrap(a: np.ndarray, b: np.ndarray, groups: np.ndarray, n_boot: int = CI_RESAMPLES,
                             seed: int = CI_SEED, level: float = CI_LEVEL) -> dict[str, Any]:
    """The difference ``mean(a) - mean(b)`` of two predictors scored on the SAME rows, with paired
    cluster-bootstrap intervals over ``groups``, per training seed and across the seeds.

    Pairing: a resample draws the layouts once and takes both predictors' mean on it, so the
    difference's spread holds only what differs between them on those rows, not how hard the
    drawn layouts are. Since both means weigh the rows alike, that is the cluster bootstrap of
    the per-row differences ``a - b`` (:func:`cluster_bootstrap_means`, the same draws as
    ``gtd evaluate``'s intervals for the same ``seed``); every seed's replicate ``r`` uses the
    same layout draw.

    Across seeds: each replicate also draws the seeds uniformly with replacement (generator
    ``SeedSequence(seed, spawn_key=(1,))``) and averages the drawn seeds' paired differences on its
    layout draw, so the interval reflects the layouts drawn and the seed-to-seed spread together
    (with one seed it is the seed's paired interval).

    Args:
        a, b: (S, N) or (N,) float: per training seed (row), each test row's metric of the two
            predictors, the rows in the same order for both and every seed.
        groups: (N,) the rows' layout labels. n_boot, seed, level: as :func:`cluster_bootstrap_ci`.

    Returns:
        ``diff`` (the mean over seeds of the per-seed differences), ``ci`` ([lo, hi] or None with
        fewer than two layouts), ``excludes_0`` (whether ``ci`` lies strictly on one side of 0;
        False without an interval), ``per_seed``: one ``{"diff", "ci", "excludes_0"}`` per seed,
        and ``n_seeds``, ``n_rows``, ``n_layouts``, ``level``.
    """
    a2, b2 = np.atleast_2d(np.asarray(a, dtype=np.float64)), np.atleast_2d(np.asarray(b, dtype=np.float64))
    g = np.asarray(groups).reshape(-1)
    if a2.ndim != 2 or a2.shape != b2.shape:
        raise ValueError(f"a and b must have the same (S, N) or (N,) shape, got {np.shape(a)} and {np.shape(b)}")
    if a2.shape[1] != g.size:
        raise ValueError(f"a and b have {a2.shape[1]} rows per seed but groups has {g.size}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    d = a2 - b2  # (S, N)
    q = [(1.0 - level) / 2.0, (1.0 + level) / 2.0]

    def _ci(means: np.ndarray | None) -> tuple[list[float] | None, bool]:
        if means is None:
            return None, False
        lo, hi = (float(x) for x in np.quantile(means, q))
        return [lo, hi], bool(lo > 0.0 or hi < 0.0)

    reps = [cluster_bootstrap_means(ds, g, n_boot, seed) for ds in d]  # S x (n_boot,) or None
    per_seed = []
    for ds, m in zip(d, reps):
        ci, excl = _ci(m)
        per_seed.append({"diff": float(ds.mean()), "ci": ci, "excludes_0": excl})
    if reps[0] is None:
        ci, excl = None, False
    else:
        r = np.stack(reps)  # (S, n_boot)
        s = r.shape[0]
        pick = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,))).integers(0, s, size=(n_boot, s))
        ci, excl = _ci(r[pick, np.arange(n_boot)[:, None]].mean(axis=1))
    return {"diff": float(d.mean(axis=1).mean()), "ci": ci, "excludes_0": excl, "per_seed": per_seed,
            "n_seeds": int(d.shape[0]), "n_rows": int(g.size), "n_layouts": len(np.unique(g)), "level": level}
