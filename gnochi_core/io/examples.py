"""Example conditioning poses shipped in gnochi_core/assets/poses/ (gnochi-pose/1 JSON)."""

from __future__ import annotations

from pathlib import Path

POSES_DIR = Path(__file__).resolve().parents[1] / "assets" / "poses"


def example_names() -> list[str]:
    return sorted(p.stem for p in POSES_DIR.glob("*.json"))


def example_path(name: str) -> Path:
    p = POSES_DIR / f"{name}.json"
    if not p.is_file():
        raise ValueError(
            f"no example pose {name!r}; shipped examples: {', '.join(example_names())}"
        )
    return p


def resolve_pose(spec: str | Path):
    """A pose from a file path, or from a shipped example's name (e.g. 'standing')."""
    from gnochi_core.io.posefile import read_pose

    path = Path(spec)
    if path.suffix.lower() in (".json", ".npz") or path.exists():
        return read_pose(path)
    return read_pose(example_path(str(spec)))
