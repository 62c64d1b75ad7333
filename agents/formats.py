"""A trained agent on disk in either of its two formats, the path telling which.

- The SB3 zip (:mod:`agents.model_io`): ``NAME.zip`` with ``NAME.json`` beside it, or a run
  folder holding ``best_model.zip``. Loading the model runs pickled code: trusted files only.
- The portable agent (:mod:`agents.portable`): a folder with ``agent.json`` and
  ``agent.safetensors``, ``NAME.safetensors`` (with ``NAME.json``), or ``NAME.json`` with
  ``NAME.safetensors`` beside it (:func:`agents.portable.portable_paths`). Plain data: nothing
  is unpickled.

Both carry the same settings, :class:`~agents.model_io.AgentSettings`, checked by one
validator (:meth:`~agents.model_io.AgentSettings.from_dict`) under each format's own
``format`` tag. :func:`load_settings` and :func:`load_agent` take an agent in either format:
what ``twolink evaluate --model``, ``twolink export --model`` and :func:`agents.evaluate` read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .model_io import AgentSettings
from .model_io import load_agent as load_zip_agent
from .model_io import load_settings as load_zip_settings
from .portable import is_portable, load_portable, load_portable_settings

__all__ = ["load_agent", "load_settings"]


def load_settings(path: str | Path) -> AgentSettings:
    """The settings of the agent at ``path``, from its JSON alone (no pickled code is run):
    a portable agent's ``agent.json`` when ``path`` names one, else the JSON beside an SB3
    zip. ``ValueError`` naming ``--model`` and the file."""
    if is_portable(path):
        return load_portable_settings(path)[0]
    return load_zip_settings(path)


def load_agent(path: str | Path, device: str = "cpu") -> tuple[Any, AgentSettings]:
    """The agent at ``path`` and its settings: a portable agent as
    (:class:`~agents.portable.PortablePolicy`, settings), from JSON and raw arrays (nothing is
    unpickled); else the SB3 model (on ``device``) and its settings (runs pickled code:
    trusted files only). Both have SB3's ``predict``."""
    if is_portable(path):
        portable = load_portable(path)
        return portable, portable.settings
    return load_zip_agent(path, device=device)
