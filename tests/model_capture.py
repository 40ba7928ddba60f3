"""Captures that follow the estimator's own model exactly (METHOD.md sections 2-5).

Used to prove the estimator inverts its model: on such data every step has an exact answer.
Backscatter phasors are the closed-form integrals J(k) of the weights of METHOD.md, so this is
independent of the numerical simulator in politof_node.sim.
"""
from __future__ import annotations

import numpy as np

from politof_node.estimator import model as scattering
from politof_node.capture import Capture
from politof_node.config import FogStart
from politof_node.geometry import Geometry


def model_capture(depth, sigma=0.8, alpha=0.4, k0=0.71, fmod_hz=80e6, b=(-0.04, 0.0, 0.0),
                  fog=FogStart("plane", 0.3), target_amp=200.0, pol_scale=400.0,
                  unpol_scale=400.0, ambient=30.0, angles=(90.0, 0.0), fx=150.0):
    """Noiseless capture of a target at ``depth`` (H, W) [m] behind fog of decay ``sigma``.

    ``target_amp`` [DN] is the target's phasor amplitude; the backscatter scales multiply the
    unit-weight integrals. Returns (capture, geometry).
    """
    depth = np.asarray(depth, dtype=np.float64)
    H, W = depth.shape
    K = np.array([[fx, 0, (W - 1) / 2], [0, fx, (H - 1) / 2], [0, 0, 1.0]])
    g = Geometry(K, (H, W), b, fmod_hz, fog)
    phi0 = g.phi0
    phiT = g.phase_from_depth(depth)
    zT = target_amp * np.exp(1j * phiT)
    sT = target_amp / k0
    si = alpha * sigma

    def Jc(k):
        return scattering.J(k, phi0)

    zSp = pol_scale * Jc(sigma - 1j)
    sSp = pol_scale * scattering.J(sigma, phi0) / k0
    zSu = unpol_scale * (Jc(si - 1j) - Jc(sigma - 1j))
    sSu = unpol_scale * (scattering.J(si, phi0) - scattering.J(sigma, phi0)) / k0
    frames = []
    for a in angles:
        c2 = np.cos(np.deg2rad(a)) ** 2          # Malus for the polarized part
        z = c2 * zSp + 0.5 * zSu + 0.5 * zT
        s = c2 * sSp + 0.5 * sSu + 0.5 * sT
        taps = [s + ambient + np.real(z * np.exp(-1j * k * np.pi / 2)) for k in range(4)]
        frames.append(np.stack(taps))
    taps = np.stack(frames).astype(np.float32)
    amb = np.full((len(angles), H, W), ambient, np.float32)
    cap = Capture(taps=taps, ambient=amb, angles_deg=np.asarray(angles, float), fmod_hz=fmod_hz,
                  K=K, light_offset_m=np.asarray(b, float), depth_gt=depth.astype(np.float32),
                  meta={"model": "closed-form", "sigma": sigma, "alpha": alpha, "k0": k0})
    return cap, g


def step_depth(H=48, W=64, near=0.5, far=0.85):
    """A depth map with a box in front of a back wall (depth edges included)."""
    d = np.full((H, W), far)
    d[H // 4: 3 * H // 4, W // 5: W // 2] = near
    d[:, 3 * W // 4:] = 0.65
    return d
