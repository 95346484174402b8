r"""The peak memory of a benchmark section (:class:`PeakMemory`).

The rise of the process's peak resident set size over a section: on Linux the peak
(VmHWM) is reset before it through ``/proc/self/clear_refs`` and read from
``/proc/self/status``; elsewhere the rise of ``resource.getrusage(RUSAGE_SELF).ru_maxrss``
(a lifetime peak, so it reads 0 once an earlier section went higher).  With a GPU, jax's
``memory_stats()["peak_bytes_in_use"]`` is recorded too.  (``tracemalloc`` is not used: it
sees neither XLA's buffers nor the un-hooked allocations, and it slows every Python
allocation during the timings.)
"""

from __future__ import annotations

import sys
from typing import Any


def _read_status_kib(key: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _read_status_kib("VmHWM") is not None
    except OSError:
        return False


def _ru_maxrss_kib() -> int | None:
    try:
        import resource
    except ImportError:
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak // 1024 if sys.platform == "darwin" else peak  # macOS reports bytes


def _device_peak_bytes() -> int | None:
    try:
        import jax

        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001 — backends without memory stats
        return None
    return None if not stats else int(stats.get("peak_bytes_in_use", 0)) or None


class PeakMemory:
    """``with PeakMemory() as m: ...`` then ``m.result()``: the rise of the process's peak
    RSS over the block (MiB), how it was measured, and the device's peak bytes if any."""

    def __enter__(self) -> PeakMemory:
        self.reset = _reset_peak_rss()
        self.start_kib = _read_status_kib("VmRSS") if self.reset else _ru_maxrss_kib()
        self.device_start = _device_peak_bytes()
        return self

    def __exit__(self, *exc: object) -> None:
        self.peak_kib = _read_status_kib("VmHWM") if self.reset else _ru_maxrss_kib()
        self.device_end = _device_peak_bytes()

    @property
    def method(self) -> str:
        if self.reset:
            return "peak RSS (VmHWM, reset per section via /proc/self/clear_refs) minus RSS " \
                   "at the section's start"
        return "rise of getrusage ru_maxrss (lifetime peak; 0 when an earlier section " \
               "went higher)"

    def result(self) -> dict[str, Any]:
        delta = None
        if self.start_kib is not None and self.peak_kib is not None:
            delta = max(0, self.peak_kib - self.start_kib) / 1024
        out: dict[str, Any] = {"peak_rss_delta_mib": delta,
                               "peak_rss_mib": None if self.peak_kib is None
                               else self.peak_kib / 1024, "method": self.method}
        if self.device_end is not None:
            out["device_peak_bytes"] = self.device_end
        return out


__all__ = ["PeakMemory"]
