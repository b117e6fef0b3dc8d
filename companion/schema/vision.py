"""Tag detection and landing-pad layout settings (DESIGN.md §1-2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class TagSpec:
    """One tag of the pad: id, black-border edge length, centre on the pad (pad frame x fwd, y right, metres)."""

    id: int = 0
    size_m: float = 0.5
    x_m: float = 0.0
    y_m: float = 0.0


@dataclass(frozen=True)
class VisionConfig:
    """Detector choice and the pad's tag bundle."""

    detector: Literal["apriltag3", "aruco"] = "apriltag3"
    family: str = "tag36h11"
    pad_tags: tuple[TagSpec, ...] = (TagSpec(),)

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        if not self.pad_tags:
            problems.append(("pad_tags", "at least one tag is required"))
        ids = [t.id for t in self.pad_tags]
        if len(set(ids)) != len(ids):
            problems.append(("pad_tags", f"tag ids must be unique, got {ids}"))
        for i, t in enumerate(self.pad_tags):
            if t.size_m <= 0:
                problems.append((f"pad_tags[{i}].size_m", "must be > 0"))
        return problems
