"""Warm starts from solved landings: a library of extremals and nearest-neighbour lookup."""

from ._library import (
    DEFAULT_WEIGHTS,
    FAR_TURN,
    LandingLibrary,
    TurnClass,
    canonical,
    default_library,
    default_library_path,
    library_from_solutions,
    load_library,
    save_library,
)

__all__ = ["DEFAULT_WEIGHTS", "FAR_TURN", "LandingLibrary", "TurnClass", "canonical", "default_library",
           "default_library_path", "library_from_solutions", "load_library", "save_library"]
