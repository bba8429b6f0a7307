"""Fault injection on the emulator's device-to-host byte stream.

:class:`Faults` holds the per-packet probabilities (parsed from the
``--faults`` spec of ``iclap emulate-wts``); :class:`FaultInjector` applies
them, packet by packet, with its own seeded random stream and counts what it
injected.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass, fields
from typing import Any

__all__ = ["Faults", "FaultInjector"]


@dataclass
class Faults:
    """Fault injection on the device-to-host byte stream (probabilities per packet).

    Attributes:
        bit_flip: flip one random bit of the packet.
        drop: delete 1..3 random bytes of the packet.
        garbage: send a burst of 1..``garbage_max`` random bytes before the packet.
        stall: pause ``stall_s`` seconds before sending the packet.
        disconnect: pull the cable (close the line) instead of sending the packet.
        disconnect_after: pull the cable after this many packets (None: never).
        stall_s: length of a stall, s.
        garbage_max: longest garbage burst, bytes.
        frames_only: inject only into periodic frame packets (command answers clean).
    """

    bit_flip: float = 0.0
    drop: float = 0.0
    garbage: float = 0.0
    stall: float = 0.0
    disconnect: float = 0.0
    disconnect_after: int | None = None
    stall_s: float = 0.2
    garbage_max: int = 64
    frames_only: bool = False

    def __post_init__(self) -> None:
        for name in ("bit_flip", "drop", "garbage", "stall", "disconnect"):
            p = getattr(self, name)
            if not (0.0 <= float(p) <= 1.0):
                raise ValueError(f"faults.{name}: a probability in [0, 1] is expected, got {p!r}")
        if self.stall_s < 0:
            raise ValueError(f"faults.stall_s: must be >= 0 s, got {self.stall_s}")
        if self.garbage_max < 1:
            raise ValueError(f"faults.garbage_max: must be >= 1 byte, got {self.garbage_max}")

    @classmethod
    def parse(cls, spec: str | None) -> Faults:
        """From ``"bit_flip=0.01,drop=0.01,stall=0.001,stall_s=0.3"`` (empty: no faults)."""
        kwargs: dict[str, Any] = {}
        names = {f.name: f.type for f in fields(cls)}
        for item in filter(None, (s.strip() for s in (spec or "").split(","))):
            key, _, val = item.partition("=")
            key = key.strip()
            if key not in names:
                raise ValueError(f"faults: unknown fault {key!r}; known: {sorted(names)}")
            if key == "frames_only":
                kwargs[key] = val.strip().lower() in ("1", "true", "yes", "")
            elif key in ("disconnect_after", "garbage_max"):
                kwargs[key] = int(val)
            else:
                kwargs[key] = float(val)
        return cls(**kwargs)


class FaultInjector:
    """Applies :class:`Faults` to outgoing packets.

    Args:
        faults: the probabilities.
        seed: seed of the injector's random stream.

    Attributes:
        injected: counts of injected faults by name.
        packets_out: packets seen so far.
    """

    def __init__(self, faults: Faults, seed: int = 0) -> None:
        self.faults = faults
        self._rng = random.Random(seed)
        self.injected = {"bit_flip": 0, "drop": 0, "garbage": 0, "stall": 0, "disconnect": 0}
        self.packets_out = 0

    def apply(self, packet: bytes, *, frame: bool = False) -> bytes | None:
        """The bytes to send for ``packet`` (possibly corrupted), or None: pull the cable instead.

        ``frame`` marks a periodic frame packet (``frames_only`` spares the others).
        A stall sleeps ``stall_s`` seconds here, before returning.
        """
        f = self.faults
        rng = self._rng
        data = bytearray(packet)
        self.packets_out += 1
        if not (frame or not f.frames_only):
            return bytes(data)
        if (f.disconnect_after is not None and self.packets_out > f.disconnect_after) or (
            f.disconnect and rng.random() < f.disconnect
        ):
            self.injected["disconnect"] += 1
            return None
        if f.stall and rng.random() < f.stall:
            self.injected["stall"] += 1
            time.sleep(f.stall_s)
        if f.bit_flip and rng.random() < f.bit_flip:
            self.injected["bit_flip"] += 1
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
        if f.drop and rng.random() < f.drop:
            self.injected["drop"] += 1
            for _ in range(rng.randint(1, min(3, len(data) - 1))):
                del data[rng.randrange(len(data))]
        if f.garbage and rng.random() < f.garbage:
            self.injected["garbage"] += 1
            burst = bytes(rng.randrange(256) for _ in range(rng.randint(1, f.garbage_max)))
            data = bytearray(burst) + data
        return bytes(data)
