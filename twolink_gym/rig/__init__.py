"""The rig: the protocol a real-time runner and a rig speak over UDP, and the simulator
playing the rig.

- :mod:`twolink_gym.rig.protocol`: protocol v1, its packets (the one Python definition);
- :mod:`twolink_gym.rig.plant`: one simulated arm stepped tick by tick under an external
  torque (:class:`RigPlant`);
- :mod:`twolink_gym.rig.serve`: the rig emulator (:class:`RigServer`, ``twolink rig serve``),
  lockstep or real time, with fault injection;
- :mod:`twolink_gym.rig.client`: the runner's side in Python (:class:`RigClient`);
- :mod:`twolink_gym.rig.cli`: the ``twolink rig`` command.

The C runner that speaks the same protocol is written by ``twolink export``
(:mod:`twolink_gym.export.runner`); docs/deploy.md, "Run it on the rig", is the guide.
"""

from .client import RigClient, RigClosed, drive
from .plant import RigPlant
from .serve import Faults, RigResult, RigServer, parse_faults

__all__ = ["Faults", "RigClient", "RigClosed", "RigPlant", "RigResult", "RigServer", "drive",
           "parse_faults"]
