"""Bounded, seeded disturbances ``w_i(t)`` (m/s^3), SPEC 1.

``w_i(t) = A sin(2 pi f t + phi_i) + sum_k b sin(2 pi nu_ik t + theta_ik)``: a sinusoid plus
band-limited "noise" made of ``K`` sinusoids of random frequency and phase, each of
amplitude ``noise/K``. It is bounded by ``w* = A + noise``, deterministic in ``t`` and drawn
from one random stream per vehicle, so a plant process on a bus reproduces exactly the
disturbance of the in-process simulation for the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nvsc.jit import njit


@dataclass(frozen=True)
class Disturbance:
    """Multisine disturbance for ``N`` vehicles.

    Attributes
    ----------
    amplitude
        Sinusoid amplitude per vehicle (m/s^3), shape ``(N,)``.
    omega
        Sinusoid angular frequency (rad/s).
    phase
        Per-vehicle phase (rad), shape ``(N,)``.
    noise_amp
        Amplitude of each noise component (m/s^3), shape ``(N, K)``.
    noise_omega, noise_phase
        Angular frequencies (rad/s) and phases (rad) of the components, shape ``(N, K)``.
    """

    amplitude: NDArray[np.float64]
    omega: float
    phase: NDArray[np.float64]
    noise_amp: NDArray[np.float64]
    noise_omega: NDArray[np.float64]
    noise_phase: NDArray[np.float64]

    @classmethod
    def build(
        cls,
        rngs: list[np.random.Generator],
        amplitude: float,
        frequency_hz: float,
        noise: float,
        components: int,
        band_hz: tuple[float, float],
    ) -> Disturbance:
        """Draw one vehicle's parameters from each generator in ``rngs``."""
        n = len(rngs)
        phase = np.empty(n)
        nom = np.empty((n, components))
        nph = np.empty((n, components))
        for i, rng in enumerate(rngs):
            phase[i] = rng.uniform(0.0, 2.0 * np.pi)
            nom[i] = 2.0 * np.pi * rng.uniform(band_hz[0], band_hz[1], components)
            nph[i] = rng.uniform(0.0, 2.0 * np.pi, components)
        namp = np.full((n, components), noise / components if components else 0.0)
        return cls(np.full(n, amplitude), 2.0 * np.pi * frequency_hz, phase, namp, nom, nph)

    @property
    def bound(self) -> NDArray[np.float64]:
        """``w*`` per vehicle (m/s^3)."""
        return np.abs(self.amplitude) + np.abs(self.noise_amp).sum(axis=1)

    def select(self, idx: list[int]) -> Disturbance:
        """The disturbance of the vehicles ``idx`` (0-based)."""
        return Disturbance(
            self.amplitude[idx],
            self.omega,
            self.phase[idx],
            self.noise_amp[idx],
            self.noise_omega[idx],
            self.noise_phase[idx],
        )

    def __call__(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """``w`` at times ``t`` (s), shape ``(len(t), N)``."""
        return multisine(
            np.ascontiguousarray(t, dtype=np.float64),
            self.amplitude,
            self.omega,
            self.phase,
            self.noise_amp,
            self.noise_omega,
            self.noise_phase,
        )


@njit(cache=True)
def multisine(t, amp, omega, phase, namp, nomega, nphase):  # pragma: no cover - jitted
    """``w`` at times ``t`` (s) (len(t), N): a sine per vehicle plus its noise components."""
    out = np.empty((t.shape[0], amp.shape[0]))
    for j in range(t.shape[0]):
        for i in range(amp.shape[0]):
            acc = amp[i] * np.sin(omega * t[j] + phase[i])
            for k in range(namp.shape[1]):
                acc += namp[i, k] * np.sin(nomega[i, k] * t[j] + nphase[i, k])
            out[j, i] = acc
    return out
