"""OpenCV optical flow wrapper (the FlowNet2 stand-in): direction convention and accuracy."""

from __future__ import annotations

import numpy as np
import pytest

import ssl_scene as sc
from uwdepth.refine.ssl.flow import flow_pair, optical_flow


# Farneback (polynomial expansion, 15 px windows) is the less accurate of the two on this small texture.
@pytest.mark.parametrize("method,tol", [("dis", 0.25), ("farneback", 0.5)])
def test_flow_recovers_a_known_shift(method, tol):
    big, _, _ = sc.render(sc.intrinsics(64, 110), 64, 110)
    # image2 = image1 shifted 3 px to the right: image2[i, j + 3] = image1[i, j]  ->  flow (du, dv) = (3, 0)
    im1 = big[:, 10:106]
    im2 = big[:, 7:103]
    fw, bw = flow_pair(im1, im2, method=method)
    core = (slice(8, -8), slice(8, -8))
    assert fw.shape == (64, 96, 2) and fw.dtype == np.float32
    assert abs(np.median(fw[core][..., 0]) - 3.0) < tol and abs(np.median(fw[core][..., 1])) < tol
    assert abs(np.median(bw[core][..., 0]) + 3.0) < tol


def test_flow_input_checks():
    a = np.zeros((8, 8, 3), np.float32)
    with pytest.raises(ValueError, match="shapes differ"):
        optical_flow(a, np.zeros((8, 9, 3), np.float32))
    with pytest.raises(ValueError, match="unknown method"):
        optical_flow(a, a, method="flownet2")
