"""Training data: samples from dataset folders with physics-respecting augmentation.

Any folder in the project's dataset layout works (:func:`uwprior.io.open_dataset`): synthetic
renderings (``uwdepth simulate``) and real RGB-D folders alike. Several folders are concatenated.

Augmentation keeps what the attenuation cue relies on: the **same** exposure gain and gamma for
R, G and B (so the per-pixel channel order and hence the sign of beta^{c,R}, ULAD-Depth Eq. 8, is
kept), sensor noise, horizontal flips, crops with mild aspect changes; optionally (``camera``,
off by default) the camera's own degradations: defocus or motion blur and JPEG compression, which
real survey frames have and renders do not; optionally (``roll``, off by default) a roll of the
camera about its optical axis (the image rotated, z-depth unchanged; the corners that leave the
frame are invalid), which breaks the renders' tie between image row and depth (issue 11: the
shipped network ranks pixels almost exactly as the image row does). No hue or per-channel
jitter (it would break the attenuation ordering) and no vertical flips (the seabed recedes upward
in the frame; a flip would teach a non-physical scene; a roll of 180 degrees is a camera held
upside down, with the light from below in the frame).

Every random choice is drawn from ``numpy.random.default_rng((seed, epoch, index))``, so a sample
is the same in every run, process and resumed run.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from uwprior.errors import InputError
from uwprior.io import check_min_size, open_dataset


@dataclass(frozen=True)
class Augment:
    """Ranges of the physics-respecting augmentation (all channels alike)."""

    crop_area: tuple = (0.55, 1.0)      # fraction of the image area kept
    aspect_jitter: tuple = (0.8, 1.25)  # crop aspect / output aspect
    gain: tuple = (0.7, 1.35)           # exposure gain, same for R, G, B
    gamma: tuple = (0.85, 1.15)         # same for R, G, B: preserves each pixel's channel order
    noise: tuple = (0.0, 0.015)         # std of additive Gaussian sensor noise
    flip: float = 0.5                   # probability of a horizontal flip
    camera: float = 0.0                 # probability of camera degradations (0 = off, the shipped recipe)
    defocus: tuple = (0.4, 1.5)         # Gaussian blur sigma, px at the training size
    motion: tuple = (3, 9)              # motion blur length, px (straight line, any angle)
    jpeg: tuple = (25, 90)              # JPEG quality of the re-encoding
    roll: float = 0.0                   # probability of a camera roll (0 = off, the shipped recipe)
    roll_deg: float = 0.0               # roll angle uniform in [-roll_deg, roll_deg] degrees


def _resize_pair(rgb, depth, size):
    """RGB by area (down) or linear (up) interpolation, depth by the nearest pixel *centre*
    (``INTER_NEAREST_EXACT``: never mixes valid depth with invalid 0; plain ``INTER_NEAREST``
    takes the top-left pixel of each block, which left the depth up to half a source pixel up and
    left of the image it belongs to)."""
    h, w = size
    interp = cv2.INTER_AREA if rgb.shape[0] > h else cv2.INTER_LINEAR
    rgb = cv2.resize(rgb, (w, h), interpolation=interp)
    if depth is not None:
        depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)
    return rgb, depth


def motion_kernel(length: int, angle_deg: float) -> np.ndarray:
    """A normalised straight-line blur kernel of ``length`` px at ``angle_deg`` (0 = horizontal)."""
    length = max(1, int(length))
    k = np.zeros((length, length), np.float32)
    c = (length - 1) / 2.0
    dx, dy = np.cos(np.radians(angle_deg)) * c, np.sin(np.radians(angle_deg)) * c
    cv2.line(k, (int(round(c - dx)), int(round(c - dy))), (int(round(c + dx)), int(round(c + dy))), 1.0, 1)
    return k / k.sum()


def defocus_blur(rgb: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian defocus blur of ``sigma`` px (reflected borders), the same for R, G, B."""
    return cv2.GaussianBlur(np.ascontiguousarray(rgb, np.float32), (0, 0), float(sigma), borderType=cv2.BORDER_REFLECT)


def motion_blur(rgb: np.ndarray, length: int, angle_deg: float) -> np.ndarray:
    """Motion blur along a ``length`` px line at ``angle_deg`` (:func:`motion_kernel`)."""
    return cv2.filter2D(np.ascontiguousarray(rgb, np.float32), -1, motion_kernel(length, angle_deg),
                        borderType=cv2.BORDER_REFLECT)


def camera_blur(rgb: np.ndarray, rng: np.random.Generator, aug: Augment = Augment()) -> np.ndarray:
    """Defocus (Gaussian, sigma from ``aug.defocus``) or motion blur (a line of ``aug.motion`` px
    at any angle), half of the time each, on an HxWx3 float32 image; the same for R, G, B."""
    if rng.random() < 0.5:
        return defocus_blur(rgb, rng.uniform(*aug.defocus))
    return motion_blur(rgb, int(rng.integers(aug.motion[0], aug.motion[1] + 1)), float(rng.uniform(0, 180)))


def jpeg_roundtrip(rgb: np.ndarray, quality: int) -> np.ndarray:
    """Encode an HxWx3 RGB float image in [0, 1] as 8-bit JPEG at ``quality`` and decode it (the
    blocks, ringing and chroma subsampling of a compressed survey frame)."""
    u8 = np.ascontiguousarray(np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)[..., ::-1])
    ok, buf = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255.0


def roll_camera(rgb: np.ndarray, depth: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Roll the camera by ``angle_deg`` about the optical axis through the image centre
    (positive = the image turns counter-clockwise). Depth is z-depth, which a roll about the
    optical axis leaves unchanged (the principal point taken at the centre, square pixels): it is
    resampled nearest-neighbour, and the pixels whose source lies outside the frame are 0
    (invalid, no loss); RGB there is the reflected image, so no hard border marks them."""
    h, w = depth.shape
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), float(angle_deg), 1.0)
    rgb = cv2.warpAffine(np.ascontiguousarray(rgb, np.float32), m, (w, h), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REFLECT_101)
    depth = cv2.warpAffine(np.ascontiguousarray(depth, np.float32), m, (w, h), flags=cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return rgb, depth


def augment_sample(rgb: np.ndarray, depth: np.ndarray, size: tuple, rng: np.random.Generator,
                   aug: Augment = Augment()) -> tuple[np.ndarray, np.ndarray]:
    """Random crop (then resize to ``size``), flip, gain, gamma, noise; with probability
    ``aug.roll`` first a camera roll (:func:`roll_camera`, angle uniform in +-``aug.roll_deg``);
    with probability ``aug.camera`` also blur before the gain (:func:`camera_blur`, optics come first) and JPEG at
    the end (:func:`jpeg_roundtrip`). Depth follows the geometry with nearest-neighbour resizing
    (invalid 0 stays 0); photometric changes apply to RGB only. With ``aug.camera == 0`` no extra
    random number is drawn (nor with ``aug.roll == 0``): the same samples as without the options."""
    if aug.roll > 0 and rng.random() < aug.roll:
        rgb, depth = roll_camera(rgb, depth, rng.uniform(-aug.roll_deg, aug.roll_deg))
    H, W = rgb.shape[:2]
    h, w = size
    area = rng.uniform(*aug.crop_area) * H * W
    aspect = (w / h) * rng.uniform(*aug.aspect_jitter)
    ch = int(round(min(H, np.sqrt(area / aspect))))
    cw = int(round(min(W, ch * aspect)))
    ch, cw = max(ch, 8), max(cw, 8)
    y0 = int(rng.integers(0, H - ch + 1))
    x0 = int(rng.integers(0, W - cw + 1))
    rgb, depth = _resize_pair(rgb[y0:y0 + ch, x0:x0 + cw], depth[y0:y0 + ch, x0:x0 + cw], size)
    if rng.random() < aug.flip:
        rgb, depth = rgb[:, ::-1], depth[:, ::-1]
    degrade = aug.camera > 0 and rng.random() < aug.camera
    if degrade:  # blur is optical (before the sensor's gain and noise), JPEG the last step
        crng = np.random.default_rng(int(rng.integers(0, 2**62)))
        rgb = camera_blur(np.ascontiguousarray(rgb, dtype=np.float32), crng, aug)
    gain = rng.uniform(*aug.gain)
    gamma = rng.uniform(*aug.gamma)
    rgb = np.clip(rgb * gain, 0.0, 1.0) ** gamma
    sigma = rng.uniform(*aug.noise)
    if sigma > 0:
        rgb = rgb + rng.normal(0.0, sigma, rgb.shape)
    if degrade:
        rgb = jpeg_roundtrip(np.clip(rgb, 0.0, 1.0), int(crng.integers(aug.jpeg[0], aug.jpeg[1] + 1)))
    return (np.ascontiguousarray(np.clip(rgb, 0.0, 1.0), dtype=np.float32),
            np.ascontiguousarray(depth, dtype=np.float32))


class DepthFolders(Dataset):
    """RGB-D training samples from one or more dataset folders.

    Parameters
    ----------
    roots : list of paths
        Dataset folders (``rgb/``, ``depth/``, ``dataset.json``); every image needs a depth map.
    preprocess : Preprocess
        The model's preprocessing; computes the prior stack on the augmented image.
    size : (H, W)
        Training resolution.
    augment : bool
        Random augmentation (training) or a plain resize (validation).
    seed : int
        Base seed of the augmentation.

    Items are dicts of float32 tensors: ``rgb`` (3, H, W) in [0, 1], ``prior`` (C, H, W) when the
    model uses priors, ``depth`` (1, H, W) metres with 0 = invalid.
    """

    def __init__(self, roots, preprocess, *, size: tuple = (240, 320), augment: bool = True,
                 seed: int = 0, aug: Augment = Augment()):
        if isinstance(roots, (str, bytes)) or not hasattr(roots, "__iter__"):
            roots = [roots]
        self.datasets = [open_dataset(r, require_depth=True) for r in roots]
        if not self.datasets:
            raise InputError("no training data folders given")
        self.index = [(i, s) for i, ds in enumerate(self.datasets) for s in ds.stems]
        self.preprocess, self.size, self.augment, self.seed, self.aug = preprocess, tuple(size), augment, seed, aug
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Choose the epoch whose augmentation draws are used (call before each epoch)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        di, stem = self.index[i]
        ds = self.datasets[di]
        s = ds.load(stem)
        check_min_size(s.rgb, name=str(ds.rgb_paths.get(stem, stem)))  # as every command: no tiny frame upscaled
        depth = s.depth.astype(np.float32)
        if self.augment:
            rng = np.random.default_rng((self.seed, self.epoch, i))
            rgb, depth = augment_sample(s.rgb, depth, self.size, rng, self.aug)
        else:
            rgb, depth = _resize_pair(s.rgb, depth, self.size)
        out = self.preprocess(rgb, resize=False)
        out["depth"] = torch.from_numpy(depth)[None]
        return out


def collate(items: list) -> dict:
    """Stack a list of sample dicts into a batch dict."""
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}
