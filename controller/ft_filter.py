"""The low-pass filter on the F/T wrench, one sample a tick.

A 2nd-order Butterworth (scipy.signal.butter, second-order sections) run causally by
scipy.signal.sosfilt on the six axes, its state kept between ticks. The loop filters the wrench
after the payload compensation and the tare, before the force is interpreted and fed to the
admittance, so what the strategies and the trial files see as ``f`` is the filtered force; the
raw reading stays in ``f_raw``.

A filter delays what it smooths: :attr:`WrenchFilter.delay` is its group delay at low
frequencies (about √2 / (2π f_c) for this order), which the rig check holds to a limit.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

ORDER = 2
AXES = 6


class WrenchFilter:
    """Low-pass filter of the six-axis wrench at `cutoff_hz` (None: passes it unchanged) for
    samples at `rate_hz`. The first sample after :meth:`reset` starts it at rest on that
    sample (no transient from zero)."""

    def __init__(self, cutoff_hz: float | None, rate_hz: float) -> None:
        if cutoff_hz is not None and not 0 < cutoff_hz < rate_hz / 2:
            raise ValueError(
                f"F/T filter cut-off {cutoff_hz:g} Hz must be above 0 and below half the "
                f"loop rate ({rate_hz / 2:g} Hz)"
            )
        self.cutoff_hz = cutoff_hz
        self.rate_hz = rate_hz
        self._sos: np.ndarray | None = None
        self._zi_unit: np.ndarray | None = None
        self._zi: np.ndarray | None = None
        self.delay = 0.0
        if cutoff_hz is not None:
            self._sos = signal.butter(ORDER, cutoff_hz, fs=rate_hz, output="sos")
            # The state of each section at rest on a unit input, one column per axis.
            unit = signal.sosfilt_zi(self._sos)
            self._zi_unit = np.repeat(unit[:, :, None], AXES, axis=2)
            b, a = signal.sos2tf(self._sos)
            _, gd = signal.group_delay((b, a), w=[cutoff_hz * 1e-3], fs=rate_hz)
            #: Group delay at low frequencies [s] (0 when off).
            self.delay = float(gd[0]) / rate_hz

    def describe(self) -> str:
        """The filter in words, for the operator."""
        if self.cutoff_hz is None:
            return "off"
        return f"{self.cutoff_hz:g} Hz Butterworth (order {ORDER}), {self.delay * 1e3:.0f} ms delay"

    def reset(self) -> None:
        """Start afresh on the next sample (after a tare, or a jump of the input)."""
        self._zi = None

    def apply(self, wrench: np.ndarray) -> np.ndarray:
        """The filtered wrench (6,) for this tick's `wrench` (6,)."""
        if self._sos is None:
            return wrench
        x = np.reshape(wrench, (1, AXES))
        if self._zi is None:
            assert self._zi_unit is not None
            self._zi = self._zi_unit * x  # at rest on this sample
        y, self._zi = signal.sosfilt(self._sos, x, axis=0, zi=self._zi)
        out: np.ndarray = y[0]
        return out
