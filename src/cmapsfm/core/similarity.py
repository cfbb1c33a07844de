"""A similarity transform of the scene: ``x' = s R x + t`` (scale, rotation, translation)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Similarity:
    """``scale`` > 0, ``rotation`` a (3, 3) rotation matrix, ``translation`` (3,)."""

    scale: float
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, float)
        if not self.scale > 0 or r.shape != (3, 3) or \
                not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) <= 0:
            raise ValueError(f"need scale > 0 and a rotation matrix, got {self.scale}, {r}")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", np.asarray(self.translation, float).reshape(3))

    def points(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) positions moved."""
        return self.scale * np.asarray(xyz, float) @ self.rotation.T + self.translation

    def directions(self, normals: np.ndarray) -> np.ndarray:
        """(N, 3) directions (normals) turned; their lengths kept."""
        return np.asarray(normals, float) @ self.rotation.T

    def record(self) -> dict:
        return {"scale": self.scale, "rotation": self.rotation.tolist(),
                "translation": self.translation.tolist()}

    @classmethod
    def from_record(cls, record: dict) -> "Similarity":
        return cls(record["scale"], np.asarray(record.get("rotation", np.eye(3))),
                   np.asarray(record.get("translation", np.zeros(3))))
