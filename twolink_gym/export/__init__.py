"""Take a controller out of the simulator: dependency-free C99, verified in the loop.

- :func:`export_controller` (:mod:`twolink_gym.export.c_controller`) writes a controller
  with gains (ncsmc, nsmc, smc, blsmc, sta, pd) as C99 for a scenario's sensing chain,
  timing and torque limit (docs/design.md §2-§3);
- :mod:`twolink_gym.export.cbuild` compiles it with the system ``cc`` and loads it with
  ctypes (:class:`CController`);
- :mod:`twolink_gym.export.loop` runs any external controller as the simulator's controller
  (:func:`run_in_loop`) and the built-in one as the reference (:func:`run_reference`);
- :mod:`twolink_gym.export.policy`: a trained network as plain data (:class:`MLPPolicy`,
  weights in safetensors, a numpy forward), which ``agents.portable`` writes and loads;
- :mod:`twolink_gym.export.c_policy`: the whole residual controller (base controller +
  network, observation builder, action filter and scale) as C99 (``export_residual``).

``twolink export`` (``agents.export_cli``) is the command over these; docs/deploy.md is the
guide.
"""

from .c_controller import (
    EXPORTABLE_CONTROLLERS,
    ExportedController,
    build_command,
    controller_sources,
    export_controller,
)
from .cbuild import CController, build_executable, build_shared, find_compiler, load_library

__all__ = ["EXPORTABLE_CONTROLLERS", "CController", "ExportedController", "build_command",
           "build_executable", "build_shared", "controller_sources", "export_controller",
           "find_compiler", "load_library"]
