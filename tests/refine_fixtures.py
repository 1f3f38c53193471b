"""Tiny rendered RGB-D dataset folders for the refine tests (no files outside tmp_path)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from uwprior.formation import render
from uwprior.io import save_image, save_json, save_npy

OCEAN_BETA = (0.45, 0.12, 0.08)
OCEAN_B = (0.05, 0.35, 0.45)


def write_tiny_dataset(root: Path, n: int = 8, *, size=(48, 64), seed: int = 0) -> Path:
    """n frames: seabed-like ramp depth (far at the top) with bumps, textured radiance, rendered
    with ocean water; depth stored as .npy metres."""
    rng = np.random.default_rng(seed)
    h, w = size
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        yy = np.linspace(1.0, 0.0, h, dtype=np.float32)[:, None].repeat(w, 1)
        bump = cv2.resize(rng.random((4, 5)).astype(np.float32), (w, h)) * 0.3
        depth = (0.8 + 6.0 * np.clip(yy + bump - 0.15, 0, 1.2)).astype(np.float32)
        J = cv2.resize(rng.random((h // 4, w // 4, 3)).astype(np.float32), (w, h),
                       interpolation=cv2.INTER_NEAREST) * 0.9
        img = render(J, depth, OCEAN_BETA, OCEAN_B)
        depth[:2, :5] = 0.0  # a few invalid pixels
        save_image(root / "rgb" / f"{i:04d}.png", img)
        save_npy(root / "depth" / f"{i:04d}.npy", depth)
    save_json(root / "dataset.json", {"depth_unit": "m", "source": "test render"})
    return root
