"""The kitchen scale under the bowl: first-order lag, noise, 0.1 g resolution, optional dropout."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ScaleParams:
    lag_s: float = 0.15          # first-order time constant of the load cell + filter
    noise_g: float = 0.05        # Gaussian noise before quantisation
    resolution_g: float = 0.1
    dropout_prob: float = 0.0    # probability per reading that the scale returns NaN


class Scale:
    """Reads the bowl's contents (kg in, grams out, like a real scale)."""

    def __init__(self, params: ScaleParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        self._filtered_g = 0.0

    def reset(self) -> None:
        self._filtered_g = 0.0

    def read(self, bowl_kg: float, dt: float) -> float:
        """One reading in grams after ``dt`` seconds; NaN on a dropout."""
        p = self.params
        alpha = 1.0 - math.exp(-dt / p.lag_s) if p.lag_s > 0 else 1.0
        self._filtered_g += alpha * (1000.0 * bowl_kg - self._filtered_g)
        if p.dropout_prob > 0 and self.rng.random() < p.dropout_prob:
            return float("nan")
        noisy = self._filtered_g + p.noise_g * self.rng.standard_normal()
        return round(noisy / p.resolution_g) * p.resolution_g
