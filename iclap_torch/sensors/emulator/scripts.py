"""Touch scripts: an exploration played as a live sequence of frames and poses for the emulator."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ...data import Exploration

__all__ = ["TouchScript"]


class TouchScript:
    """One exploration played as a live touch sequence (a frame source with poses).

    Timeline in steps of ``step_ms``: ``lead_steps`` idle (baseline) frames,
    then for every reading: ramp frames ``baseline + floor(f * (reading -
    baseline)^+)`` for ``f`` in ``ramp``, the reading itself, the ramp back,
    and ``gap_steps`` idle frames. Ramp frames carry strictly less load than
    the reading, so ``segment_contacts(frames, baseline, mode="peak")``
    returns exactly the stored readings (any threshold the readings pass),
    provided the stream is sampled at least once per step. The pad stays at
    the reading's position during a press and moves linearly between presses.

    Args:
        exploration: the readings (frames (T, rows, cols) counts, positions (T, 3) mm).
        step_ms: duration of one step, ms (200: the paper's 5 frames/s).
        lead_steps: idle steps before the first touch (>= the recorder's baseline frames + 1).
        ramp: fractions in (0, 1) of the ramp-up frames.
        gap_steps: idle steps after each touch (>= 1).
        noise_counts: idle frames get uniform integer noise in [0, noise_counts]
            (keep it below the contact threshold).
        seed: seed of that noise.
    """

    def __init__(
        self,
        exploration: Exploration,
        *,
        step_ms: int = 200,
        lead_steps: int = 8,
        ramp: tuple[float, ...] = (0.35, 0.7),
        gap_steps: int = 3,
        noise_counts: int = 0,
        seed: int = 0,
    ) -> None:
        if not isinstance(exploration, Exploration):
            raise ValueError(f"exploration: expected an Exploration, got {type(exploration).__name__}")
        if int(step_ms) < 1:
            raise ValueError(f"step_ms: must be >= 1 ms, got {step_ms}")
        if int(lead_steps) < 1 or int(gap_steps) < 1:
            raise ValueError(f"lead_steps and gap_steps: must be >= 1, got {lead_steps}, {gap_steps}")
        if any(not (0.0 < float(f) < 1.0) for f in ramp):
            raise ValueError(f"ramp: fractions must be in (0, 1), got {ramp!r}")
        if int(noise_counts) < 0:
            raise ValueError(f"noise_counts: must be >= 0, got {noise_counts}")
        self.exploration = exploration
        self.step_ms = int(step_ms)
        T, rows, cols = exploration.frames.shape
        base = (
            np.zeros((rows, cols), np.int64) if exploration.baseline is None else exploration.baseline.astype(np.int64)
        )
        self.baseline = base.astype(np.uint16)
        rng = np.random.default_rng(seed)
        frames: list[np.ndarray] = []
        owner: Any = []  # list, then an array
        steps: list[int] = []

        def idle() -> np.ndarray:
            if noise_counts:
                return np.clip(base + rng.integers(0, int(noise_counts) + 1, base.shape), 0, 65535).astype(np.uint16)
            return base.astype(np.uint16)

        for _ in range(int(lead_steps)):
            frames.append(idle())
            owner.append(-1)
        ramp = tuple(sorted(float(f) for f in ramp))
        for i in range(T):
            r = exploration.frames[i].astype(np.int64)
            up = np.clip(r - base, 0, None)
            ramp_frames = [(base + np.floor(f * up).astype(np.int64)).astype(np.uint16) for f in ramp]
            for fr in ramp_frames:
                frames.append(fr)
                owner.append(i)
            steps.append(len(frames))
            frames.append(exploration.frames[i].copy())
            owner.append(i)
            for fr in reversed(ramp_frames):
                frames.append(fr)
                owner.append(i)
            for _ in range(int(gap_steps)):
                frames.append(idle())
                owner.append(-1)
        self.frames = np.stack(frames).astype(np.uint16)
        self.reading_steps = np.asarray(steps, dtype=np.int64)
        owner = np.asarray(owner)
        # poses per step: reading position during a press, linear between presses
        N = len(frames)
        pos = np.zeros((N, 3))
        quat = None if exploration.orientations is None else np.zeros((N, 4))
        orientations: Any = exploration.orientations  # not None where quat is not None
        press = np.flatnonzero(owner >= 0)
        if T:
            for k in range(N):
                if owner[k] >= 0:
                    j = owner[k]
                    pos[k] = exploration.positions[j]
                    if quat is not None:
                        quat[k] = orientations[j]
                    continue
                nxt = press[press > k]
                prv = press[press < k]
                if len(prv) == 0:
                    j = owner[nxt[0]]
                    pos[k] = exploration.positions[j]
                    if quat is not None:
                        quat[k] = orientations[j]
                elif len(nxt) == 0:
                    j = owner[prv[-1]]
                    pos[k] = exploration.positions[j]
                    if quat is not None:
                        quat[k] = orientations[j]
                else:
                    a, b = prv[-1], nxt[0]
                    w = (k - a) / (b - a)
                    pos[k] = (1 - w) * exploration.positions[owner[a]] + w * exploration.positions[owner[b]]
                    if quat is not None:
                        quat[k] = orientations[owner[a] if w < 0.5 else owner[b]]
        self.positions = pos
        self.orientations = quat

    @property
    def num_steps(self) -> int:
        return int(self.frames.shape[0])

    @property
    def duration_s(self) -> float:
        """Length of the scripted sequence, s (idle baseline frames afterwards)."""
        return self.num_steps * self.step_ms / 1000.0

    @property
    def reading_times(self) -> np.ndarray:
        """(T,) script time of each reading's peak frame, s."""
        return self.reading_steps * self.step_ms / 1000.0

    def step_index(self, t_s: ArrayLike) -> np.ndarray:
        """Step index of script times ``t_s`` (any shape, s), clamped to the script."""
        t = np.asarray(t_s, dtype=np.float64)
        k = np.floor(t * 1000.0 / self.step_ms + 1e-6).astype(np.int64)
        return np.clip(k, 0, self.num_steps - 1)

    def frame_at(self, t_s: float) -> np.ndarray:
        """(rows, cols) uint16 frame at script time ``t_s`` (s); idle after the end."""
        if t_s * 1000.0 >= self.num_steps * self.step_ms:
            return self.baseline
        return self.frames[int(self.step_index(t_s))]

    __call__ = frame_at

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray | None]:
        """Poses at script times: ((T, 3) mm, (T, 4) (w, x, y, z) or None)."""
        k = self.step_index(np.asarray(timestamps, dtype=np.float64).reshape(-1))
        return self.positions[k].copy(), None if self.orientations is None else self.orientations[k].copy()

    def write_pose_csv(self, path: str | os.PathLike, sample_ms: int = 10) -> None:
        """Write the pose timeline as a plain ``t,x,y,z[,qw,qx,qy,qz]`` CSV (s since
        the start of acquisition, mm), sampled every ``sample_ms`` ms (piecewise constant)."""
        t = np.arange(0, self.num_steps * self.step_ms, max(1, int(sample_ms))) / 1000.0
        p, q = self.poses_at(t)
        header = "t,x,y,z" + (",qw,qx,qy,qz" if q is not None else "")
        cols = [t[:, None], p] + ([q] if q is not None else [])
        data = np.concatenate(cols, axis=1)
        tmp = f"{path}.tmp"
        np.savetxt(tmp, data, delimiter=",", header=header, comments="", fmt="%.17g")
        os.replace(tmp, path)
