"""Arena: the static world a mission flies in (pydantic model + geometric queries)."""

from imavctl.arena.model import Arena, Marker, Pole, Wall, Window, load_arena

__all__ = ["Arena", "Marker", "Pole", "Wall", "Window", "load_arena"]
