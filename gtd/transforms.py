"""Label geometry and image operations of the gtd data pipeline (pure functions, no I/O).

Coordinates follow :mod:`gfie.camera`: pixels ``(u, v) = (column, row)`` with integer
coordinates at pixel centres, camera frame x right, y down, z forward, metres. All crop
and flip arithmetic happens here in full-resolution pixel units, on a :class:`Geometry`;
the images are cut and resized to match, so labels stay exact whatever resolution the
pixels were decoded at.

Normalised coordinates follow GFIE: ``u / W`` and ``v / H`` (no half-pixel offset), with
``W x H`` the size of the (cropped) full-resolution frame.

Randomness: :func:`sample_augmentation` takes an explicit ``numpy.random.Generator`` and
always makes the same draws in the same order, so switching one augmentation off never
changes the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from gtd.keypoints import COCO17_FLIP

# ImageNet statistics of RGB in [0, 1] (torchvision's backbones expect them).
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


# Head-box jitter: each side moves outwards by a fraction of the box size drawn from
# U(0, HEAD_JITTER). The box only grows, so the privacy blur still covers the whole head.
HEAD_JITTER = 0.1
# Colour jitter: brightness, contrast and saturation factors drawn from U(1 - s, 1 + s).
COLOR_JITTER = 0.4
# Privacy blur: Gaussian with sigma = HEAD_BLUR_SIGMA * the longer side of the head box (in the
# pixels being blurred). At 1/4 of the head size, the blur's half-maximum width is ~0.6 head
# widths, wider than the distance between the eyes: eyes, nose and mouth merge into one blob.
HEAD_BLUR_SIGMA = 0.25
# Head crop of the face-based baseline: the head box grown by 10% (5% of its width/height
# added on each side), as GFIE's head-crop gaze module.
HEAD_CROP_EXPAND = 0.1


@dataclass(frozen=True)
class Geometry:
    """The labels of one sample in pixels of a full-resolution frame (float64 arrays).

    size: ``(W, H)`` of the frame, pixels.
    intrinsics: (4,) ``[fx, fy, cx, cy]``, pixels.
    head_box: (4,) ``[x_min, y_min, x_max, y_max]``, pixels.
    eye_uv, target_uv: (2,) pixels. eye_xyz, target_xyz: (3,) metres, camera frame.
    keypoints: (17, 3) ``[u, v, conf]`` pixels (NaN = missing), or None.
    other_boxes: (K, 4) head boxes of the frame's other people (blurred too), pixels.
    """

    size: tuple[int, int]
    intrinsics: np.ndarray
    head_box: np.ndarray
    eye_uv: np.ndarray
    target_uv: np.ndarray
    eye_xyz: np.ndarray
    target_xyz: np.ndarray
    keypoints: np.ndarray | None = None
    other_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))


@dataclass(frozen=True)
class Augmentation:
    """One sample's augmentation, applied in this order.

    head_jitter: (x_min, y_min, x_max, y_max) fractions of the box width/height by which each
        side moves outwards, or None.
    crop: (x0, y0, x1, y1) integer full-resolution pixels; the crop keeps columns
        ``x0 .. x1 - 1`` and rows ``y0 .. y1 - 1``; or None.
    flip: mirror left-right.
    color: (brightness, contrast, saturation) factors (1 = unchanged), or None.
    """

    head_jitter: tuple[float, float, float, float] | None = None
    crop: tuple[int, int, int, int] | None = None
    flip: bool = False
    color: tuple[float, float, float] | None = None


def jitter_head_box(g: Geometry, fractions: tuple[float, float, float, float]) -> Geometry:
    """Grow the head box by ``fractions`` of its size on each side, clipped to the frame."""
    x0, y0, x1, y1 = g.head_box
    bw, bh = x1 - x0, y1 - y0
    fx0, fy0, fx1, fy1 = fractions
    w, h = g.size
    box = np.array([max(0.0, x0 - fx0 * bw), max(0.0, y0 - fy0 * bh),
                    min(w - 1.0, x1 + fx1 * bw), min(h - 1.0, y1 + fy1 * bh)])
    return replace(g, head_box=box)


def crop_geometry(g: Geometry, crop: tuple[int, int, int, int]) -> Geometry:
    """Labels of the frame cut to columns ``x0 .. x1 - 1`` and rows ``y0 .. y1 - 1``.

    Pixel coordinates and the principal point move by ``(-x0, -y0)``; the size becomes
    ``(x1 - x0, y1 - y0)``; 3D labels are unchanged (the camera does not move).
    """
    x0, y0, x1, y1 = (int(c) for c in crop)
    w, h = g.size
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise ValueError(f"crop {crop} is not a non-empty window of a {w}x{h} frame")
    off = np.array([x0, y0], dtype=np.float64)
    k = g.intrinsics.copy()
    k[2:] -= off
    kp = None
    if g.keypoints is not None:
        kp = g.keypoints.copy()
        kp[:, :2] -= off
    return replace(g, size=(x1 - x0, y1 - y0), intrinsics=k, head_box=g.head_box - np.tile(off, 2),
                   eye_uv=g.eye_uv - off, target_uv=g.target_uv - off, keypoints=kp,
                   other_boxes=g.other_boxes - np.tile(off, 2))


def _flip_boxes(boxes: np.ndarray, w: int) -> np.ndarray:
    """(..., 4) boxes mirrored: x -> W - 1 - x, the min and max columns swapped."""
    out = boxes.copy()
    out[..., 0] = w - 1 - boxes[..., 2]
    out[..., 2] = w - 1 - boxes[..., 0]
    return out


def flip_geometry(g: Geometry) -> Geometry:
    """Labels of the left-right mirrored frame (its own inverse).

    Pixel centres map as ``u -> W - 1 - u`` (column c becomes column W - 1 - c), the principal
    point as ``cx -> W - 1 - cx``, and 3D points as ``X -> -X``: projecting a mirrored point
    with the mirrored intrinsics gives the mirrored pixel. Key points also swap left and
    right joints (:data:`gtd.keypoints.COCO17_FLIP`), so ``left_eye`` stays the person's own left eye.
    """
    w = g.size[0]
    k = g.intrinsics.copy()
    k[2] = w - 1 - k[2]
    mirror = np.array([-1.0, 1.0, 1.0])

    def flip_uv(uv: np.ndarray) -> np.ndarray:
        return np.array([w - 1 - uv[0], uv[1]])

    kp = None
    if g.keypoints is not None:
        kp = g.keypoints[list(COCO17_FLIP)].copy()
        kp[:, 0] = w - 1 - kp[:, 0]
    return replace(g, intrinsics=k, head_box=_flip_boxes(g.head_box, w), eye_uv=flip_uv(g.eye_uv),
                   target_uv=flip_uv(g.target_uv), eye_xyz=g.eye_xyz * mirror,
                   target_xyz=g.target_xyz * mirror, keypoints=kp,
                   other_boxes=_flip_boxes(g.other_boxes, w))


def sample_augmentation(rng: np.random.Generator, g: Geometry, *, prob: float = 0.5,
                        head_jitter: bool = True, crop: bool = True, flip: bool = True,
                        color: bool = True, align: int = 1) -> Augmentation:
    """Draw GFIE's augmentations for one sample, each applied with probability ``prob``.

    The random crop keeps the (jittered) head box, the eye and the target inside: ``x0`` is
    uniform over the columns left of all of them and ``x1`` over those right of all of them
    (likewise for rows); the crop window is then widened to multiples of ``align`` pixels
    (the JPEG decoding scale, see :mod:`gtd.data`), which keeps it inside the frame when
    ``align`` divides the frame size. Targets outside the frame are clamped to it first.
    The generator always makes 15 draws, whatever the flags.
    """
    u = rng.random(15)
    w, h = g.size
    jit = tuple(float(f) for f in HEAD_JITTER * u[1:5]) if head_jitter and u[0] < prob else None
    g2 = jitter_head_box(g, jit) if jit is not None else g
    win = None
    if crop and u[5] < prob:
        xs = np.array([g2.head_box[0], g2.head_box[2], g2.eye_uv[0], g2.target_uv[0]])
        ys = np.array([g2.head_box[1], g2.head_box[3], g2.eye_uv[1], g2.target_uv[1]])
        xs, ys = np.clip(xs, 0, w - 1), np.clip(ys, 0, h - 1)
        ax, bx = math.floor(xs.min()), math.ceil(xs.max()) + 1  # x0 <= ax, x1 >= bx
        ay, by = math.floor(ys.min()), math.ceil(ys.max()) + 1
        bx, by = min(bx, w), min(by, h)
        x0 = int(u[6] * (ax + 1))
        y0 = int(u[7] * (ay + 1))
        x1 = bx + int(u[8] * (w - bx + 1))
        y1 = by + int(u[9] * (h - by + 1))
        x0, y0 = x0 // align * align, y0 // align * align
        x1, y1 = min(w, -(-x1 // align) * align), min(h, -(-y1 // align) * align)
        win = (x0, y0, x1, y1)
    do_flip = bool(flip and u[10] < prob)
    col = None
    if color and u[11] < prob:
        col = tuple(float(c) for c in 1.0 + COLOR_JITTER * (2.0 * u[12:15] - 1.0))
    return Augmentation(head_jitter=jit, crop=win, flip=do_flip, color=col)


def apply_geometry(g: Geometry, aug: Augmentation | None) -> Geometry:
    """The labels after ``aug``'s jitter, crop and flip (colour does not move anything)."""
    if aug is None:
        return g
    if aug.head_jitter is not None:
        g = jitter_head_box(g, aug.head_jitter)
    if aug.crop is not None:
        g = crop_geometry(g, aug.crop)
    if aug.flip:
        g = flip_geometry(g)
    return g


def box_region(box_norm: np.ndarray, size: int) -> tuple[int, int, int, int]:
    """Pixels of a ``size x size`` map covered by a normalised box.

    box_norm: (4,) ``[x_min, y_min, x_max, y_max]`` in [0, 1] units of the frame.
    returns ``(c0, r0, c1, r1)``: columns ``c0 .. c1 - 1`` and rows ``r0 .. r1 - 1`` (clipped to
    the map; empty when the box lies outside it). A box inside the map covers >= 1 pixel.
    """
    s = size
    c0 = min(max(math.floor(box_norm[0] * s), 0), s)
    r0 = min(max(math.floor(box_norm[1] * s), 0), s)
    c1 = min(max(math.ceil(box_norm[2] * s), 0), s)
    r1 = min(max(math.ceil(box_norm[3] * s), 0), s)
    if c1 <= c0 and box_norm[2] * s > 0 and box_norm[0] * s < s:  # thinner than a pixel
        c0 = min(c0, s - 1)
        c1 = c0 + 1
    if r1 <= r0 and box_norm[3] * s > 0 and box_norm[1] * s < s:
        r0 = min(r0, s - 1)
        r1 = r0 + 1
    return c0, r0, max(c1, c0), max(r1, r0)


def head_mask(box_norm: np.ndarray, size: int) -> np.ndarray:
    """(size, size) float32 {0, 1} head-location mask: 1 on :func:`box_region` of the box."""
    m = np.zeros((size, size), dtype=np.float32)
    c0, r0, c1, r1 = box_region(box_norm, size)
    m[r0:r1, c0:c1] = 1.0
    return m


def blur_boxes(image: np.ndarray, boxes_norm: np.ndarray) -> np.ndarray:
    """Privacy blur: Gaussian-blur each box of ``image`` in place and return it.

    image: (S, S, 3) float32 or uint8 (float32 is ~6x faster: OpenCV's uint8 Gaussian is
    bit-exact and slow for large kernels), any square size. boxes_norm: (K, 4) normalised boxes. Only the
    pixels of :func:`box_region` change; the blur reads a margin of 3 sigma around each box
    (edges reflected) so the region does not keep its own mean as a fingerprint. sigma =
    ``HEAD_BLUR_SIGMA`` * the box's longer side in pixels of ``image`` (at least 1 pixel).
    """
    s = image.shape[0]
    for box in np.asarray(boxes_norm, dtype=np.float64).reshape(-1, 4):
        c0, r0, c1, r1 = box_region(box, s)
        if c1 <= c0 or r1 <= r0:
            continue
        side = max((box[2] - box[0]) * s, (box[3] - box[1]) * s, 1.0)
        sigma = max(HEAD_BLUR_SIGMA * side, 1.0)
        rad = math.ceil(3.0 * sigma)
        pc0, pr0 = max(c0 - rad, 0), max(r0 - rad, 0)
        pc1, pr1 = min(c1 + rad, s), min(r1 + rad, s)
        patch = cv2.GaussianBlur(image[pr0:pr1, pc0:pc1], (2 * rad + 1, 2 * rad + 1), sigma,
                                 borderType=cv2.BORDER_REFLECT_101)
        image[r0:r1, c0:c1] = patch[r0 - pr0:r1 - pr0, c0 - pc0:c1 - pc0]
    return image


def color_jitter(images: list[np.ndarray], factors: tuple[float, float, float]) -> list[np.ndarray]:
    """Brightness, then contrast, then saturation (torchvision's definitions), in place.

    images: (..., 3) float32 RGB in [0, 1]; all get the same factors. Contrast blends with
    the mean grey level of the first image (the scene) so that a head crop is adjusted like
    the scene it comes from. Results are clipped to [0, 1].
    """
    b, c, s = factors
    grey_w = np.array([0.299, 0.587, 0.114], dtype=np.float32)
    mean = None
    for img in images:
        np.multiply(img, b, out=img)
        np.clip(img, 0.0, 1.0, out=img)
        if mean is None:
            mean = float((img @ grey_w).mean())
        img *= c
        img += (1.0 - c) * mean
        np.clip(img, 0.0, 1.0, out=img)
        grey = (img @ grey_w)[..., None]
        img *= s
        img += (1.0 - s) * grey
        np.clip(img, 0.0, 1.0, out=img)
    return images


def to_chw_normalized(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 RGB in [0, 1] -> (3, H, W) float32 ImageNet-normalised."""
    out = np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32)  # (3, H, W)
    out -= IMAGENET_MEAN[:, None, None]
    out *= (1.0 / IMAGENET_STD)[:, None, None]
    return out


# OpenCV's bicubic kernel parameter (Keys' cubic convolution with a = -0.75).
_CUBIC_A = -0.75


def cubic_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Source taps of ``cv2.resize(..., INTER_CUBIC)`` along one axis of ``n_in -> n_out`` pixels.

    Output pixel ``j`` reads input pixels ``floor(x) - 1 .. floor(x) + 2`` (clamped to the
    array, as OpenCV's replicated border) with ``x = (j + 0.5) * n_in / n_out - 0.5``.
    Returns ``(index, weight)``: (n_out, 4) intp and (n_out, 4) float64, weights summing to 1.
    """
    x = (np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5
    i0 = np.floor(x)
    f = (x - i0)[:, None]
    a = _CUBIC_A
    t = np.concatenate([f + 1.0, f, 1.0 - f, 2.0 - f], axis=1)  # distances to the 4 taps
    near = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0
    far = ((a * t - 5.0 * a) * t + 8.0 * a) * t - 4.0 * a
    w = np.where(t <= 1.0, near, far)
    w[:, 3] = 1.0 - w[:, :3].sum(axis=1)
    idx = np.clip(i0.astype(np.intp)[:, None] + np.arange(-1, 3), 0, n_in - 1)
    return idx, w


def resize_depth(depth: np.ndarray, size: int) -> np.ndarray:
    """Invalid-aware bicubic resize (OpenCV's ``INTER_CUBIC`` kernel) of a depth map to ``size x size``.

    depth: (H, W) float metres (a memory map is fine: only the rows and columns the kernel
    reads are touched, about ``4 size x 4 size`` pixels); NaN, inf and values <= 0 are invalid.

    - An output pixel whose 4x4 taps are all valid is ``cv2.resize(depth, (size, size),
      interpolation=cv2.INTER_CUBIC)`` (to float32 rounding), clipped at 0 (the cubic
      kernel may overshoot slightly at depth edges).
    - One with some invalid taps is the average of its valid taps weighted by the absolute
      cubic weights, renormalised over those taps: a convex combination of real depths, so no
      value blended with a hole (a depth halfway to the camera) and no overshoot.
    - Only a pixel all of whose taps (of non-zero weight) are invalid is invalid (0).

    Real time-of-flight depth is speckled with isolated invalid pixels; a resize that
    invalidates every output touching one would lose most of a 1920x1080 -> 224 map.

    Returns (size, size) float32 metres, 0 = invalid; an unchanged size copies the map.
    """
    h, w = depth.shape
    ir, wr = cubic_taps(h, size)  # (S, 4)
    ic, wc = cubic_taps(w, size)
    rows, ir = np.unique(ir, return_inverse=True)
    cols, ic = np.unique(ic, return_inverse=True)
    ir, ic = ir.reshape(size, 4), ic.reshape(size, 4)
    sub = np.array(depth[rows][:, cols], dtype=np.float32)  # (R, C), the pixels read
    invalid = ~(np.isfinite(sub) & (sub > 0))
    any_invalid = bool(invalid.any())
    if any_invalid:
        sub[invalid] = 0.0
    wr, wc = wr.astype(np.float32), wc.astype(np.float32)

    def separable(img: np.ndarray, kr: np.ndarray, kc: np.ndarray) -> np.ndarray:
        tmp = kr[:, 0, None] * img[ir[:, 0]]  # (S, C): interpolated along rows
        for k in range(1, 4):
            tmp += kr[:, k, None] * img[ir[:, k]]
        res = kc[None, :, 0] * tmp[:, ic[:, 0]]  # (S, S)
        for k in range(1, 4):
            res += kc[None, :, k] * tmp[:, ic[:, k]]
        return res

    out = separable(sub, wr, wc)
    np.maximum(out, 0.0, out=out)
    if any_invalid:
        valid = (~invalid).astype(np.float32)
        ar, ac = np.abs(wr), np.abs(wc)
        den_all = separable(np.ones_like(valid), ar, ac)  # (S, S): sum of |w| over all taps
        den = separable(valid, ar, ac)  # ... over the valid taps
        partial = den < den_all * (1.0 - 1e-6)  # some tap of non-zero weight is invalid
        num = separable(sub, ar, ac)
        with np.errstate(invalid="ignore", divide="ignore"):
            fill = np.where(den > 0, num / np.maximum(den, np.float32(1e-30)), 0.0)
        out = np.where(partial, fill, out).astype(np.float32)
    return out


def gaussian_heatmap(target_norm: np.ndarray, size: int, sigma: float) -> np.ndarray:
    """GFIE's ground-truth heatmap: a Gaussian at ``target * size`` with its peak scaled to 1.

    target_norm: (2,) ``(u, v)`` normalised. The centre ``(u * size, v * size)`` (grid cell
    ``(col, row)``, cells at integer coordinates, no half-cell offset, as GFIE's argmax) is
    clamped to the map, so a target at the border or outside still gives a peak of 1.
    Returns (size, size) float32 with maximum exactly 1.
    """
    cu = min(max(float(target_norm[0]) * size, 0.0), size - 1.0)
    cv = min(max(float(target_norm[1]) * size, 0.0), size - 1.0)
    x = np.arange(size, dtype=np.float64)
    gx = np.exp(-((x - cu) ** 2) / (2.0 * sigma**2))
    gy = np.exp(-((x - cv) ** 2) / (2.0 * sigma**2))
    hm = np.outer(gy, gx)
    return (hm / hm.max()).astype(np.float32)


def crop_resize(image: np.ndarray, box: np.ndarray, size: int, scale: int = 1) -> np.ndarray:
    """Cut a box out of an image and resize it to ``size x size`` (bilinear; outside = 0).

    image: (h, w, C) uint8, decoded at 1/``scale`` of the full resolution (a JPEG decoded
    reduced by ``scale``). box: (4,) ``[x_min, y_min, x_max, y_max]`` in full-resolution
    pixels (continuous; may extend beyond the image, which is filled with 0). Output pixel
    ``j`` samples full-resolution ``x_min + (j + 0.5) * (x_max - x_min) / size``.
    """
    x0, y0, x1, y1 = (float(c) for c in box)
    ax, ay = (x1 - x0) / size, (y1 - y0) / size
    # full-res coordinate X -> reduced image coordinate (X + 0.5) / scale - 0.5
    m = np.array([[ax / scale, 0.0, (x0 + 0.5 * ax + 0.5) / scale - 0.5],
                  [0.0, ay / scale, (y0 + 0.5 * ay + 0.5) / scale - 0.5]])
    interp = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    return cv2.warpAffine(image, m, (size, size), flags=interp, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=0)


def head_crop_box(head_box: np.ndarray) -> np.ndarray:
    """(4,) head box grown by ``HEAD_CROP_EXPAND`` of its width/height (half on each side)."""
    x0, y0, x1, y1 = head_box
    ex, ey = 0.5 * HEAD_CROP_EXPAND * (x1 - x0), 0.5 * HEAD_CROP_EXPAND * (y1 - y0)
    return np.array([x0 - ex, y0 - ey, x1 + ex, y1 + ey])
