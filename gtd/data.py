"""GFIE-layout dataset for gaze target detection (the real GFIE, or a synthgaze folder).

Reads the layout of GFIE (Hu et al., CVPR 2023) described in ``docs/format.md``:
``rgb/{split}/scene{N}/{FFFF}.jpg``, ``depth/{split}/scene{N}/{FFFF}.npy`` (float metres, NaN
invalid) or ``.png`` (uint16 millimetres, 0 invalid), ``CameraKinect.npy``,
``{split}_annotation.txt``, plus synthgaze's optional ``extras/{split}/scene{N}/{FFFF}.json``
(key points, per-frame intrinsics). One sample per annotation row (one row per person per
frame). All labels follow :mod:`gfie.camera` (OpenCV camera frame, metres; integer
pixel coordinates at pixel centres); normalised 2D coordinates are GFIE's ``u / W, v / H``.

One sample's way: annotation row -> labels in full-resolution pixels
(:class:`gtd.transforms.Geometry`) -> augmentation (jitter, crop, flip: exact arithmetic
on the labels; the pixels are cut and resized to match) -> privacy blur -> tensors.

Privacy: with ``DataConfig.blur_head`` (the default), the scene image is Gaussian-blurred
inside the head box of every person of the frame (sigma = 1/4 of the box's longer side,
:data:`gtd.transforms.HEAD_BLUR_SIGMA`) before any model sees it. ``head_crop`` is the
unblurred face of the face-based baseline; set ``head_crop_size=None`` for a pipeline that
never touches a face.

Reproducible augmentation: sample ``i`` of epoch ``e`` draws from
``numpy.random.default_rng(SeedSequence(seed, spawn_key=(AUGMENT_STREAM, e, i)))``, so
the augmentation depends only on ``(seed, epoch, index)``, never on worker count, batch
composition or order. Call ``dataset.set_epoch(e)`` before iterating epoch ``e``; the
loaders of :func:`make_loader` start fresh workers per epoch (``persistent_workers=False``),
which copy the dataset and therefore see the new epoch.
"""

from __future__ import annotations

import logging
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler
from tqdm import tqdm

from gfie.annotations import annotation_rows, read_annotations
from gfie.camera import read_intrinsics
from gfie.depth import read_depth
from gfie.errors import DatasetError
from gfie.extras import KEYPOINT_KEYS, extras_numbers, person_keypoints, read_extras
from gfie.layout import CAMERA_FILE, frame_file
from gfie.readers import image_problem, image_size, jpeg_tail_problem
from gtd import transforms as T
from gtd.geometry import KEYPOINT_MIN_CONF, POSE_JOINTS, keypoints_3d, normalize_pose

log = logging.getLogger(__name__)

# spawn_key stream of the augmentation generators (apart from any other use of the seed).
AUGMENT_STREAM = 7
# JPEG decoding scales tried (libjpeg decodes at 1/2, 1/4, 1/8 for a fraction of the cost).
DECODE_SCALES = (8, 4, 2)
# A reduced decode must keep at least this many pixels per output pixel on the short side.
MIN_DECODE_OVERSAMPLING = 2.0
_EXTRAS_CACHE = 512  # frames of parsed extras JSON kept per dataset copy (per worker)

KEYPOINTS_HOWTO = (
    "GFIE ships no skeletons: run a COCO-17 2D pose estimator on the RGB frames and write, per "
    "frame, extras/{split}/scene{N}/{FFFF}.json with at least "
    '{"persons": [{"keypoints_2d_detected": [[u, v, conf] x 17]}]} (see docs/format.md, '
    '"Keypoints for the real GFIE"), or use keypoints=None for a model that needs none'
)


@dataclass(frozen=True)
class DataConfig:
    """What a sample contains and how it is augmented (stored in checkpoints).

    image_size: S, side of the scene image, head mask and depth map (224 as GFIE; 112 for
        CPU presets). Resizing ignores the aspect ratio (GFIE).
    heatmap_size: side of the ground-truth heatmap (64 as GFIE).
    heatmap_sigma: Gaussian sigma in heatmap cells; None = 3 * heatmap_size / 64 (GFIE's 3 at
        64, scaled so that it covers the same fraction of the image at any size).
    head_crop_size: side of the (unblurred) head crop of the face-based baseline, or None to
        compute none.
    joints: ``"upper"`` (13 joints, the paper) or ``"full"`` (17) key points.
    keypoints: ``"detected"`` (extras' ``keypoints_2d_detected``), ``"exact"``
        (``keypoints_2d``, whose visibility flag serves as the confidence: 0 = outside the
        image = missing), or None when the model uses no key points.
    keypoint_min_conf: the confidence a joint needs to count as valid, the same for every
        source (:data:`gtd.geometry.KEYPOINT_MIN_CONF`, 0.3, by default).
    blur_head: the privacy rule: blur inside head boxes before any model sees the image.
    aug_head_jitter, aug_crop, aug_flip, aug_color: GFIE's augmentations, each applied with
        probability ``aug_prob`` (only for ``train=True`` datasets).
    reduced_decode: decode JPEGs at 1/2, 1/4 or 1/8 resolution when ``image_size`` is much
        smaller than the frame (never when a head crop is needed); labels stay exact.
    scene: make the scene image and head mask (False for a model that reads neither, e.g. a
        pose + depth gaze module: its samples then skip the JPEG decoding).
    """

    image_size: int = 224
    heatmap_size: int = 64
    heatmap_sigma: float | None = None
    head_crop_size: int | None = 224
    joints: str = "upper"
    keypoints: str | None = "detected"
    keypoint_min_conf: float = KEYPOINT_MIN_CONF
    blur_head: bool = True
    aug_head_jitter: bool = True
    aug_crop: bool = True
    aug_flip: bool = True
    aug_color: bool = True
    aug_prob: float = 0.5
    reduced_decode: bool = True
    scene: bool = True

    def __post_init__(self) -> None:
        for name in ("image_size", "heatmap_size"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"DataConfig.{name} must be a positive int, got {v!r}")
        if self.head_crop_size is not None and (not isinstance(self.head_crop_size, int)
                                                or self.head_crop_size < 1):
            raise ValueError(f"DataConfig.head_crop_size must be a positive int or None, "
                             f"got {self.head_crop_size!r}")
        if self.heatmap_sigma is not None and not self.heatmap_sigma > 0:
            raise ValueError(f"DataConfig.heatmap_sigma must be > 0 or None, got {self.heatmap_sigma!r}")
        if self.joints not in POSE_JOINTS:
            raise ValueError(f"DataConfig.joints must be one of {sorted(POSE_JOINTS)}, got {self.joints!r}")
        if self.keypoints is not None and self.keypoints not in KEYPOINT_KEYS:
            raise ValueError(f"DataConfig.keypoints must be one of {sorted(KEYPOINT_KEYS)} or None, "
                             f"got {self.keypoints!r}")
        if not 0.0 <= self.keypoint_min_conf <= 1.0:
            raise ValueError(f"DataConfig.keypoint_min_conf must be in [0, 1], got {self.keypoint_min_conf!r}")
        if not 0.0 <= self.aug_prob <= 1.0:
            raise ValueError(f"DataConfig.aug_prob must be in [0, 1], got {self.aug_prob!r}")

    @property
    def sigma(self) -> float:
        """The heatmap sigma in cells (``heatmap_sigma`` or 3 * heatmap_size / 64)."""
        return float(self.heatmap_sigma) if self.heatmap_sigma is not None else 3.0 * self.heatmap_size / 64


# ---------------------------------------------------------------------------------------
# Files


def decode_scale(width: int, height: int, config: DataConfig) -> int:
    """JPEG decoding scale (1, 2, 4 or 8) for a ``width x height`` frame.

    The largest scale that divides both sides (so full-resolution pixel boundaries stay
    exact) and keeps ``MIN_DECODE_OVERSAMPLING * image_size`` pixels on the short side;
    1 when a head crop is needed (it wants the face's full resolution) or
    ``reduced_decode`` is off.
    """
    if not config.reduced_decode or config.head_crop_size is not None:
        return 1
    for r in DECODE_SCALES:
        if width % r == 0 and height % r == 0 and min(width, height) / r >= (
                MIN_DECODE_OVERSAMPLING * config.image_size):
            return r
    return 1


_REDUCED_FLAGS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                  8: cv2.IMREAD_REDUCED_COLOR_8}


def decode_rgb(path: Path, scale: int) -> np.ndarray:
    """(h, w, 3) uint8 BGR, decoded at 1/scale; the file is checked first
    (:func:`gfie.readers.image_problem`: within the pixel limit, a JPEG not cut short).

    Raises:
        DatasetError: naming the file and the reason.
    """
    why = image_problem(path)
    img = cv2.imread(str(path), _REDUCED_FLAGS[scale]) if why is None else None
    if img is None:
        raise DatasetError(f"cannot read image {path}: {why or 'OpenCV cannot decode it'}")
    return img


# ---------------------------------------------------------------------------------------
# Dataset


class GFIEDataset(Dataset):
    """One split of a GFIE-layout folder; one sample per annotation row.

    Args:
        root: the dataset folder (holding ``rgb/``, ``depth/``, ``CameraKinect.npy``,
            ``{split}_annotation.txt``, optionally ``extras/``).
        split: ``"train"``, ``"valid"`` or ``"test"`` (any ``{split}_annotation.txt`` works).
        config: :class:`DataConfig`.
        train: apply the augmentations (reproducibly, see :meth:`set_epoch`).
        seed: master seed of the augmentations.

    Each sample (``dataset[i]``) is a dict of tensors, float32 unless said; ``S`` =
    ``image_size``, ``W x H`` = the (cropped) full-resolution frame:

    - ``image`` (3, S, S): RGB resized with aspect ignored, the head box of every person of
      the frame blurred if ``blur_head``, colour-jittered, ImageNet-normalised.
    - ``head_mask`` (1, S, S): {0, 1}, 1 on the head box (:func:`gtd.transforms.box_region`).
    - ``depth`` (1, S, S): metres, bicubic from full resolution, 0 = invalid
      (:func:`gtd.transforms.resize_depth`: invalid pixels never bleed into valid ones).
    - ``keypoints`` (J, 2), ``keypoints_valid`` (J,) bool: :func:`gtd.geometry.normalize_pose`
      of the (cropped, flipped) key points; ``keypoints_conf`` (J,) their confidences (0 where
      invalid); ``keypoints_3d`` (J, 3) metres relative to the eye, ``keypoints_3d_valid``
      (J,) bool: :func:`gtd.geometry.keypoints_3d`; only when ``config.keypoints`` is set.
    - ``head_crop`` (3, Sh, Sh): the UNBLURRED head box grown by 10%, ImageNet-normalised;
      only when ``config.head_crop_size`` is set.
    - ``eye_xyz``, ``target_xyz`` (3,): metres, camera frame. ``gaze_vec`` (3,): unit vector
      ``normalize(target_xyz - eye_xyz)``.
    - ``eye_uv``, ``target_uv`` (2,): ``(u / W, v / H)``. ``head_box`` (4,): normalised the same.
    - ``heatmap`` (1, Hm, Hm): Gaussian at ``target_uv * Hm``, peak 1
      (:func:`gtd.transforms.gaussian_heatmap`).
    - ``intrinsics`` (4,): ``[fx, fy, cx, cy]`` of the (cropped, flipped) full-resolution frame.
    - ``full_size`` (2,): ``[W, H]``. ``index`` () int64: the row.
    """

    def __init__(self, root: str | os.PathLike, split: str, config: DataConfig, train: bool,
                 seed: int = 0) -> None:
        self.root = Path(root)
        self.split = str(split)
        self.config = config
        self.train = bool(train)
        if int(seed) < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        self.seed = int(seed)
        self.epoch = 0
        if not self.root.is_dir():
            raise DatasetError(f"dataset folder {self.root} does not exist")
        ann = self.root / f"{self.split}_annotation.txt"
        if not (self.root / "rgb").is_dir() or not (self.root / "depth").is_dir():
            raise DatasetError(f"{self.root} is not a GFIE-layout folder: expected "
                               f"rgb/{{split}}/scene{{N}}/, "
                               f"depth/{{split}}/scene{{N}}/, CameraKinect.npy and {{split}}_annotation.txt "
                               f"(see docs/format.md)")
        if not ann.is_file():
            found = sorted(p.name for p in self.root.glob("*_annotation.txt"))
            raise DatasetError(f"{self.root} has no {ann.name} (split {self.split!r}); annotation files "
                               f"found: {', '.join(found) or 'none'}")
        self.columns = read_annotations(ann)
        self._n = len(self.columns["scene_id"])
        self._intrinsics = read_intrinsics(self.root / CAMERA_FILE)
        c = self.columns
        self._person_index = c["person_index"] if "person_index" in c else np.zeros(self._n, np.int64)
        gaze = np.stack([c["gaze_X"] - c["eye_X"], c["gaze_Y"] - c["eye_Y"], c["gaze_Z"] - c["eye_Z"]], 1)
        short = np.linalg.norm(gaze, axis=1) < 1e-9
        if short.any():
            k = int(np.flatnonzero(short)[0])
            raise DatasetError(f"{ann} line {k + 2}: the gaze target coincides with the eye "
                               f"(no gaze direction)")
        # rows of the same frame (their head boxes are all blurred)
        keys = np.stack([c["scene_id"], c["frame_id"]], 1)
        _, frame_of_row = np.unique(keys, axis=0, return_inverse=True)
        order = np.argsort(frame_of_row.reshape(-1), kind="stable")
        bounds = np.flatnonzero(np.diff(frame_of_row.reshape(-1)[order])) + 1
        groups = np.split(order, bounds)
        self._frame_rows = [None] * self._n
        for g in groups:
            for r in g:
                self._frame_rows[r] = g
        self._rows: list[dict[str, Any]] | None = None
        self._extras_cache: OrderedDict[Path, dict | None] = OrderedDict()
        self._tables: dict[str, np.ndarray | None] | None = None
        self.has_extras = (self.root / "extras" / self.split).is_dir()
        self._depth_ext = ".npy"
        self.image_size: tuple[int, int] | None = None  # (W, H) of the first frame
        if self._n == 0:
            log.info("%s has no rows: the %s split of %s is empty", ann, self.split, self.root)
            return
        # What the first row tells about the whole split.
        self._depth_ext = None
        for ext in (".npy", ".png"):
            if self._path("depth", 0, ext).is_file():
                self._depth_ext = ext
                break
        if self._depth_ext is None:
            raise DatasetError(f"no depth for the first row of {ann.name}: expected "
                               f"{self._path('depth', 0, '.npy')} (or .png)")
        if not self._path("rgb", 0, ".jpg").is_file():
            raise DatasetError(f"no image for the first row of {ann.name}: expected "
                               f"{self._path('rgb', 0, '.jpg')}")
        if config.keypoints is not None:
            if not self.has_extras:
                raise DatasetError(f"DataConfig.keypoints={config.keypoints!r} needs key points, but "
                                   f"{self.root / 'extras' / self.split} does not exist. {KEYPOINTS_HOWTO}")
            p0 = self._path("extras", 0, ".json")
            if not p0.is_file():
                raise DatasetError(f"missing extras file {p0} (row 0). {KEYPOINTS_HOWTO}")
            try:
                person_keypoints(read_extras(p0), int(self._person_index[0]), KEYPOINT_KEYS[config.keypoints],
                                 where=f"{p0} (row 0)")
            except DatasetError as e:
                raise DatasetError(f"{e}. {KEYPOINTS_HOWTO}") from None
        depth0 = read_depth(self._path("depth", 0, self._depth_ext), mmap=True)
        self.image_size = (int(depth0.shape[1]), int(depth0.shape[0]))
        log.info("GFIE %s split of %s: %d rows, %dx%d, depth %s, extras %s, train=%s", self.split, self.root,
                 self._n, *self.image_size, self._depth_ext, "yes" if self.has_extras else "no", self.train)

    def preflight(self, progress: bool = False) -> None:
        """Check every file the split's rows refer to, before any training or evaluation step.

        Reads headers only (image and depth sizes; an ``.npy`` depth map is memory-mapped, not
        loaded), each JPEG's last bytes (a JPEG cut short lacks its end-of-image marker) and,
        when the model reads key points, every extras JSON: each row's rgb and depth exist, are
        readable, within :data:`gfie.readers.MAX_IMAGE_PIXELS` and have the same size, and
        its key points are there. A split of 1920x1080 GFIE frames takes a few milliseconds
        per frame.

        Raises:
            DatasetError: the first problem, naming the file and the row.
        """
        seen: dict[Path, tuple[int, int]] = {}
        for i in tqdm(range(self._n), desc=f"checking {self.split}", unit="row", disable=not progress):
            rgb = self._path("rgb", i, ".jpg")
            if rgb not in seen:
                depth_path = self._depth_path(i)
                if depth_path.stat().st_size == 0:
                    raise DatasetError(f"depth file {depth_path} is empty (row {i})")
                d = read_depth(depth_path, mmap=True)
                if not rgb.is_file():
                    raise DatasetError(f"missing image {rgb} (row {i})")
                size = image_size(rgb, where=f"image {rgb} (row {i})")
                why = jpeg_tail_problem(rgb)
                if why:
                    raise DatasetError(f"image {rgb} (row {i}): {why}")
                if size != (d.shape[1], d.shape[0]):
                    raise DatasetError(f"image {rgb} is {size[0]}x{size[1]} but its depth map {depth_path} "
                                       f"is {d.shape[1]}x{d.shape[0]} (row {i})")
                seen[rgb] = size
        self._row_tables(progress=progress)

    # -- bookkeeping -------------------------------------------------------------------

    def __len__(self) -> int:
        return self._n

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentations of epoch ``epoch`` (call before iterating it)."""
        if int(epoch) < 0:
            raise ValueError(f"epoch must be >= 0, got {epoch}")
        self.epoch = int(epoch)

    @property
    def rows(self) -> list[dict[str, Any]]:
        """The annotation table as one dict per row (column -> Python scalar), for reports."""
        if self._rows is None:
            self._rows = annotation_rows(self.columns)
        return self._rows

    def frame_extras(self, i: int) -> dict | None:
        """The parsed extras JSON of row ``i``'s frame (synthgaze's, see docs/format.md), for
        reports; None when the split has no extras or the frame has no extras file."""
        return self._extras(self._check_index(i))

    def rng(self, index: int) -> np.random.Generator:
        """The augmentation generator of sample ``index`` at the current epoch."""
        ss = np.random.SeedSequence(self.seed, spawn_key=(AUGMENT_STREAM, self.epoch, int(index)))
        return np.random.default_rng(ss)

    def _check_index(self, i: int) -> int:
        i = int(i)
        if not -self._n <= i < self._n:
            raise IndexError(f"index {i} out of range for a dataset of {self._n} rows")
        return i % self._n

    def _path(self, kind: str, i: int, ext: str) -> Path:
        return frame_file(self.root, kind, self.split, self.columns["scene_id"][i], self.columns["frame_id"][i],
                          ext)

    def _depth_path(self, i: int) -> Path:
        p = self._path("depth", i, self._depth_ext)
        if p.is_file():
            return p
        other = self._path("depth", i, ".png" if self._depth_ext == ".npy" else ".npy")
        if other.is_file():
            return other
        raise DatasetError(f"missing depth file {p} (row {i})")

    def _extras(self, i: int) -> dict | None:
        """Parsed extras JSON of row ``i``'s frame; None when the split has no extras or the
        frame has no extras file."""
        if not self.has_extras:
            return None
        p = self._path("extras", i, ".json")
        if p in self._extras_cache:
            self._extras_cache.move_to_end(p)
            return self._extras_cache[p]
        data = read_extras(p) if p.is_file() else None
        self._extras_cache[p] = data
        if len(self._extras_cache) > _EXTRAS_CACHE:
            self._extras_cache.popitem(last=False)
        return data

    def _row_tables(self, progress: bool = False) -> dict[str, np.ndarray | None]:
        """What the extras say about every row, parsed once per dataset (not per sample):
        ``intrinsics`` (N, 4) (the frame's own, else ``CameraKinect.npy``'s), ``keypoints``
        (N, 17, 3) or None when the config reads none, ``image_size`` (N, 2) declared (W, H), -1
        when not declared. Build it before starting loader workers (``preflight`` does), so
        that they inherit it instead of parsing every JSON again each epoch."""
        if self._tables is not None:
            return self._tables
        n = self._n
        intr = np.tile(self._intrinsics, (n, 1))
        size = np.full((n, 2), -1, dtype=np.int64)
        kp = np.full((n, 17, 3), np.nan) if self.config.keypoints is not None else None
        key = KEYPOINT_KEYS[self.config.keypoints] if kp is not None else None
        groups = {id(g): g for g in self._frame_rows}.values()
        for g in tqdm(groups, desc=f"reading {self.split} extras", unit="frame", disable=not progress):
            p = self._path("extras", int(g[0]), ".json")
            ex = read_extras(p) if self.has_extras and p.is_file() else None
            if ex is None and kp is not None:
                raise DatasetError(f"missing extras file {p} (row {int(g[0])}). {KEYPOINTS_HOWTO}")
            if ex is None:
                continue
            if "intrinsics" in ex:
                intr[g] = extras_numbers(ex["intrinsics"], 4, f"{p}: intrinsics [fx, fy, cx, cy]")
            if "image_size" in ex:
                size[g] = extras_numbers(ex["image_size"], 2, f"{p}: image_size [W, H]", integer=True)
            for r in g:
                if kp is not None:
                    try:
                        kp[r] = person_keypoints(ex, int(self._person_index[r]), key, where=f"{p} (row {r})")
                    except DatasetError as e:
                        raise DatasetError(f"{e}. {KEYPOINTS_HOWTO}") from None
        self._tables = {"intrinsics": intr, "keypoints": kp, "image_size": size}
        return self._tables

    def _frame_intrinsics(self, i: int) -> np.ndarray:
        return self._row_tables()["intrinsics"][i].copy()

    def keypoints(self, i: int) -> np.ndarray:
        """(17, 3) float64 [u, v, conf] pixels of row ``i``'s person, NaN where missing.

        Raises:
            DatasetError: the split's config reads no key points, or they are missing.
        """
        kp = self._row_tables()["keypoints"]
        if kp is None:
            raise DatasetError("this dataset's config reads no key points (DataConfig.keypoints is None)")
        return kp[self._check_index(i)].copy()

    def geometry(self, i: int, size: tuple[int, int] | None = None) -> T.Geometry:
        """Labels of row ``i`` in full-resolution pixels, before augmentation.

        ``size`` = ``(W, H)`` of the frame (read from its depth map when None).
        """
        i = self._check_index(i)
        c = self.columns
        if size is None:
            d = read_depth(self._depth_path(i), mmap=True)
            size = (int(d.shape[1]), int(d.shape[0]))
        others = [r for r in self._frame_rows[i] if r != i]
        ob = np.array([[c["h_x_min"][r], c["h_y_min"][r], c["h_x_max"][r], c["h_y_max"][r]] for r in others],
                      dtype=np.float64).reshape(-1, 4)
        return T.Geometry(
            size=(int(size[0]), int(size[1])),
            intrinsics=self._frame_intrinsics(i),
            head_box=np.array([c["h_x_min"][i], c["h_y_min"][i], c["h_x_max"][i], c["h_y_max"][i]]),
            eye_uv=np.array([c["eye_u"][i], c["eye_v"][i]]),
            target_uv=np.array([c["gaze_u"][i], c["gaze_v"][i]]),
            eye_xyz=np.array([c["eye_X"][i], c["eye_Y"][i], c["eye_Z"][i]]),
            target_xyz=np.array([c["gaze_X"][i], c["gaze_Y"][i], c["gaze_Z"][i]]),
            keypoints=self.keypoints(i) if self.config.keypoints is not None else None,
            other_boxes=ob,
        )

    # -- samples -----------------------------------------------------------------------

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        i = self._check_index(i)
        return self.sample(i, rng=self.rng(i) if self.train else None)

    def sample(self, i: int, rng: np.random.Generator | None = None,
               augmentation: T.Augmentation | None = None) -> dict[str, torch.Tensor]:
        """Sample ``i`` (see the class docstring), augmented by ``augmentation`` if given, else
        by one drawn from ``rng`` if given, else not augmented (whatever ``train`` says)."""
        i = self._check_index(i)
        cfg = self.config
        depth_full = read_depth(self._depth_path(i))  # (H, W) float32, NaN invalid
        h_full, w_full = depth_full.shape
        declared = self._row_tables()["image_size"][i]
        if declared[0] >= 0 and tuple(declared) != (w_full, h_full):
            raise DatasetError(f"{self._path('extras', i, '.json')} says image_size {declared.tolist()}, "
                               f"the depth map is {w_full}x{h_full}")
        g0 = self.geometry(i, size=(w_full, h_full))
        scale = decode_scale(w_full, h_full, cfg)
        aug = augmentation
        if aug is None and rng is not None:
            aug = T.sample_augmentation(rng, g0, prob=cfg.aug_prob, head_jitter=cfg.aug_head_jitter,
                                        crop=cfg.aug_crop, flip=cfg.aug_flip, color=cfg.aug_color,
                                        align=scale)
        aug = aug or T.Augmentation()
        g_pre = T.apply_geometry(g0, T.Augmentation(head_jitter=aug.head_jitter, crop=aug.crop))
        g = T.flip_geometry(g_pre) if aug.flip else g_pre
        x0, y0, x1, y1 = aug.crop if aug.crop is not None else (0, 0, w_full, h_full)
        if any(v % scale for v in (x0, y0, x1, y1)):
            scale = 1  # a crop off the decoding grid: decode at full resolution to stay exact

        # scene image: decode (maybe reduced), cut, resize, flip; blur and jitter in frame_inputs
        scene = head_crop = None
        if cfg.scene or cfg.head_crop_size is not None:
            bgr = decode_rgb(self._path("rgb", i, ".jpg"), scale)
            want = (-(-h_full // scale), -(-w_full // scale))
            if bgr.shape[:2] != want:
                raise DatasetError(f"image {self._path('rgb', i, '.jpg')} is {bgr.shape[1] * scale}x"
                                   f"{bgr.shape[0] * scale} but its depth map is {w_full}x{h_full}")
            if cfg.scene:
                scene = scene_image(bgr[y0 // scale:-(-y1 // scale), x0 // scale:-(-x1 // scale)],
                                    cfg.image_size, aug.flip)
            if cfg.head_crop_size is not None:
                box = T.head_crop_box(g_pre.head_box) + np.array([x0, y0, x0, y0], dtype=np.float64)
                hc = cv2.cvtColor(T.crop_resize(bgr, box, cfg.head_crop_size, scale), cv2.COLOR_BGR2RGB)
                if aug.flip:
                    hc = hc[:, ::-1]
                head_crop = hc.astype(np.float32) * np.float32(1.0 / 255.0)
        depth = depth_full[y0:y1, x0:x1]
        if aug.flip:
            depth = depth[:, ::-1]
        out = frame_inputs(scene, depth, g, cfg, color=aug.color, head_crop=head_crop)

        size2 = np.array(g.size, dtype=np.float64)
        target_uv = g.target_uv / size2
        gaze = g.target_xyz - g.eye_xyz
        labels = {"target_xyz": g.target_xyz, "gaze_vec": gaze / np.linalg.norm(gaze), "target_uv": target_uv}
        out.update({k: torch.from_numpy(np.asarray(v, dtype=np.float32)) for k, v in labels.items()})
        out["heatmap"] = torch.from_numpy(T.gaussian_heatmap(target_uv, cfg.heatmap_size, cfg.sigma)[None])
        out["index"] = torch.tensor(i, dtype=torch.int64)
        return out

    def load_eval(self, i: int) -> dict[str, Any]:
        """Full-resolution, un-augmented data of row ``i`` for GFIE's evaluation protocol.

        Returns numpy data: ``depth`` (H, W) float32 metres, invalid (NaN) -> 0;
        ``intrinsics`` (4,) float64 ``[fx, fy, cx, cy]``; ``eye_xyz``, ``target_xyz``,
        ``gaze_vec`` (3,) float64 metres / unit; ``eye_uv``, ``target_uv`` (2,) and
        ``head_box`` (4,) float64 normalised by ``(W, H)``; ``image_size`` ``(H, W)``;
        ``scene_id``, ``frame_id``, ``person_index``, ``index`` ints.
        """
        i = self._check_index(i)
        depth = np.nan_to_num(read_depth(self._depth_path(i)), nan=0.0, posinf=0.0, neginf=0.0)
        h, w = depth.shape
        g = self.geometry(i, size=(w, h))
        size2 = np.array([w, h], dtype=np.float64)
        gaze = g.target_xyz - g.eye_xyz
        return {
            "depth": depth.astype(np.float32, copy=False),
            "intrinsics": g.intrinsics,
            "eye_xyz": g.eye_xyz, "target_xyz": g.target_xyz, "gaze_vec": gaze / np.linalg.norm(gaze),
            "eye_uv": g.eye_uv / size2, "target_uv": g.target_uv / size2,
            "head_box": g.head_box / np.tile(size2, 2),
            "image_size": (h, w),
            "scene_id": int(self.columns["scene_id"][i]), "frame_id": int(self.columns["frame_id"][i]),
            "person_index": int(self._person_index[i]), "index": i,
        }


def scene_image(bgr: np.ndarray, size: int, flip: bool = False) -> np.ndarray:
    """A (possibly cut) BGR frame -> the (size, size, 3) float32 RGB scene in [0, 1], unblurred.

    Resized with the aspect ratio ignored (GFIE), area-averaged when shrinking; mirrored
    left-right when ``flip``.
    """
    down = bgr.shape[0] > size or bgr.shape[1] > size
    scene = cv2.resize(bgr, (size, size), interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)
    scene = cv2.cvtColor(scene, cv2.COLOR_BGR2RGB)
    if flip:
        scene = scene[:, ::-1]
    return np.ascontiguousarray(scene, dtype=np.float32) * np.float32(1.0 / 255.0)


def frame_inputs(scene: np.ndarray | None, depth: np.ndarray, g: T.Geometry, config: DataConfig,
                 color: tuple[float, float, float] | None = None,
                 head_crop: np.ndarray | None = None) -> dict[str, torch.Tensor]:
    """Everything a model reads about one person in one frame; no ground truth is used.

    The one place where model inputs are made, for training and evaluation samples and for
    raw frames without annotations (``gtd predict``).

    Args:
        scene: (S, S, 3) float32 RGB in [0, 1], unblurred (:func:`scene_image`), modified in place;
            or None for a model that reads no scene (no ``image`` nor ``head_mask`` then).
        depth: (H, W) float metres of the same (cut, flipped) frame at full resolution; NaN,
            inf and values <= 0 are invalid; a memory map is fine.
        g: the person's geometry in that frame's pixels (``target_*`` are not read).
        config: the data configuration (blur, joints, keypoints, sizes).
        color: colour-jitter factors applied after the blur (augmentation), or None.
        head_crop: (Sh, Sh, 3) float32 RGB in [0, 1], the unblurred head crop, or None.

    Returns:
        ``image`` (3, S, S) ImageNet-normalised (head boxes blurred when ``config.blur_head``),
        ``head_mask`` (1, S, S), ``depth`` (1, S, S) metres (0 = invalid); when ``g.keypoints``
        is given ``keypoints`` (J, 2) and ``keypoints_valid`` (J,) bool
        (:func:`gtd.geometry.normalize_pose`), ``keypoints_conf`` (J,) the confidences in [0, 1]
        (0 where invalid), ``keypoints_3d`` (J, 3) metres relative to the eye and
        ``keypoints_3d_valid`` (J,) bool (:func:`gtd.geometry.keypoints_3d`); ``head_crop``
        (3, Sh, Sh) when given; and float32 ``eye_xyz`` (3,) metres, ``eye_uv`` (2,) and ``head_box`` (4,)
        normalised by ``(W, H)``, ``intrinsics`` (4,) px, ``full_size`` (2,) ``[W, H]``.
    """
    s = config.image_size
    w, h = g.size
    norm = np.array([w, h, w, h], dtype=np.float64)
    box_n = g.head_box / norm
    out = {"depth": torch.from_numpy(T.resize_depth(depth, s)[None])}
    if scene is not None:
        if config.blur_head:
            T.blur_boxes(scene, np.vstack([box_n[None], g.other_boxes / norm]))
        images = [scene] if head_crop is None else [scene, head_crop]
        if color is not None:
            T.color_jitter(images, color)
        out["image"] = torch.from_numpy(T.to_chw_normalized(scene))
        out["head_mask"] = torch.from_numpy(T.head_mask(box_n, s)[None])
    elif head_crop is not None and color is not None:
        T.color_jitter([head_crop], color)
    if g.keypoints is not None:
        kp, valid = normalize_pose(g.keypoints, config.joints, config.keypoint_min_conf)
        conf = np.clip(np.nan_to_num(g.keypoints[:len(valid), 2]), 0.0, 1.0) * valid
        k3, v3 = keypoints_3d(g.keypoints, depth, g.intrinsics, g.eye_xyz, config.joints,
                              config.keypoint_min_conf)
        out.update(keypoints=torch.from_numpy(kp), keypoints_valid=torch.from_numpy(valid),
                   keypoints_conf=torch.from_numpy(conf.astype(np.float32)),
                   keypoints_3d=torch.from_numpy(k3), keypoints_3d_valid=torch.from_numpy(v3))
    if head_crop is not None:
        out["head_crop"] = torch.from_numpy(T.to_chw_normalized(head_crop))
    size2 = np.array([w, h], dtype=np.float64)
    f32 = {"eye_xyz": g.eye_xyz, "eye_uv": g.eye_uv / size2, "head_box": box_n, "intrinsics": g.intrinsics,
           "full_size": size2}
    out.update({k: torch.from_numpy(np.asarray(v, dtype=np.float32)) for k, v in f32.items()})
    return out


def _worker_init(worker_id: int) -> None:
    """One torch thread per worker (the cores are shared by the workers); seed the global
    generators of any third-party code from torch's per-worker seed (gtd itself uses none).

    OpenCV's thread count is left alone: ``cv2.setNumThreads`` in a forked worker can wait
    forever on the parent's pool threads, which do not exist in the child.
    """
    del worker_id
    torch.set_num_threads(1)
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)  # for third-party code only: gtd passes generators explicitly
    import random

    random.seed(seed)


def make_loader(dataset: Dataset, batch_size: int, shuffle: bool, num_workers: int, seed: int,
                drop_last: bool = False, shard: tuple[int, int] | None = None) -> DataLoader:
    """A DataLoader whose shuffling order comes from a generator seeded with ``seed``.

    Workers start fresh each epoch (``persistent_workers=False``) so that a
    :meth:`GFIEDataset.set_epoch` made before iterating reaches them. Given the same seed,
    the sequence of epochs reproduces the same batches whatever ``num_workers``.

    ``shard=(rank, world_size)``: this process's part of a data-parallel epoch, drawn by torch's
    ``DistributedSampler`` seeded with ``seed``. The global order (``randperm`` of the dataset)
    is the same for any ``world_size``; rank ``r`` takes its indices ``r, r + world_size, ...``,
    so with ``batch_size`` per process, step ``s`` of the ranks together covers the same
    ``world_size * batch_size`` samples as step ``s`` of one process with the whole batch
    (that order differs from the one of ``shard=None``). The last ``len % world_size``
    indices of the order are dropped, so that every rank takes the same number of steps.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if num_workers < 0:
        raise ValueError(f"num_workers must be >= 0, got {num_workers}")
    gen = torch.Generator()
    gen.manual_seed(int(seed))
    sampler = None
    if shard is not None:
        rank, world = shard
        sampler = DistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=shuffle, seed=int(seed),
                                     drop_last=True)
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle if sampler is None else None,
                      sampler=sampler, num_workers=num_workers,
                      generator=gen, worker_init_fn=_worker_init if num_workers > 0 else None,
                      drop_last=drop_last, persistent_workers=False)
