"""Adam's moment estimates (Kingma & Ba 2015), shared by the optimizers and baselines that use it."""

from __future__ import annotations

from typing import Any

import numpy as np


class AdamMoments:
    """First and second moment estimates of a gradient; :meth:`step` gives Adam's bias-corrected step.

    ``step(g, lr)`` updates the moments with ``g`` and returns
    ``lr * m_hat / (sqrt(v_hat) + eps)``: add it to ascend, subtract it to descend.
    """

    def __init__(self, size: int, *, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8) -> None:
        self.beta1, self.beta2, self.eps = float(beta1), float(beta2), float(eps)
        self.m = np.zeros(size)
        self.v = np.zeros(size)
        self.steps = 0

    def step(self, g: np.ndarray, lr: float = 1.0) -> np.ndarray:
        """Update the moments with ``g``; the bias-corrected step of size ``lr``."""
        self.steps += 1
        self.m = self.beta1 * self.m + (1.0 - self.beta1) * g
        self.v = self.beta2 * self.v + (1.0 - self.beta2) * (g * g)
        m_hat = self.m / (1.0 - self.beta1 ** self.steps)
        v_hat = self.v / (1.0 - self.beta2 ** self.steps)
        return lr * m_hat / (np.sqrt(v_hat) + self.eps)

    def state_dict(self) -> dict[str, Any]:
        """``{"m", "v", "steps"}`` as JSON-able values."""
        return {"m": self.m.tolist(), "v": self.v.tolist(), "steps": self.steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.m = np.asarray(state["m"], dtype=float)
        self.v = np.asarray(state["v"], dtype=float)
        self.steps = int(state["steps"])
