"""Water by the revised underwater image formation model (Akkaynak & Treibitz, CVPR 2018,
"A Revised Underwater Image Formation Model"; CVPR 2019, "Sea-thru").

A surface point's radiance ``J`` reaches the camera over a range ``z`` as
``I = J exp(-beta_D z) + B_inf (1 - exp(-beta_B z))``, per channel, with the direct signal's
attenuation ``beta_D`` and the backscatter's ``beta_B`` apart, and the backscatter rising
towards the veiling light ``B_inf``. The ambient light reaching the floor is itself filtered
over the water above it; a light on the camera falls off with the square of its range and is
attenuated on its way out as well as back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Water:
    """Per-channel (R, G, B) coefficients in 1/m, and the veiling light (0..1, before the
    ambient light's filtering)."""

    attenuation: tuple[float, float, float]
    backscatter: tuple[float, float, float]
    veil: tuple[float, float, float]

    def scaled(self, factor: float) -> "Water":
        """The same water with its coefficients times ``factor`` (0: no water)."""
        return Water(tuple(factor * v for v in self.attenuation),
                     tuple(factor * v for v in self.backscatter), self.veil)

    def ambient(self, depth: float) -> np.ndarray:
        """The ambient light at ``depth`` metres below the surface, per channel ``(3,)``."""
        return np.exp(-np.asarray(self.attenuation) * depth).astype(np.float32)

    def formation(self, radiance: np.ndarray, distance: np.ndarray, ambient: np.ndarray
                  ) -> np.ndarray:
        """What the camera receives: ``radiance`` ``(N, 3)`` linear at the surface, seen over
        ``distance`` ``(N,)`` metres (``inf``: open water, the veiling light alone)."""
        z = distance[:, None].astype(np.float32)
        beta_d = np.asarray(self.attenuation, np.float32)
        beta_b = np.asarray(self.backscatter, np.float32)
        seen = np.isfinite(z)
        direct = np.where(seen, radiance * np.exp(-beta_d * np.where(seen, z, 0)), 0)
        veil = np.asarray(self.veil, np.float32) * ambient
        return direct + veil * np.where(seen, 1 - np.exp(-beta_b * np.where(seen, z, 0)), 1)


#: Presets, clear (oceanic, Jerlov I-II) to turbid (coastal, Jerlov 7C-9C): red lost first in
#: clear water, all channels in turbid water, where backscatter veils what is left.
WATERS = {
    "clear": Water((0.40, 0.10, 0.06), (0.05, 0.08, 0.10), (0.02, 0.20, 0.30)),
    "coastal": Water((0.60, 0.30, 0.35), (0.25, 0.35, 0.35), (0.06, 0.30, 0.28)),
    "turbid": Water((1.00, 0.80, 0.95), (0.80, 0.95, 0.95), (0.15, 0.35, 0.30)),
}
