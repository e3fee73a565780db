"""Quiet JSBSim instances of the AH-1S with the stick mapping the hover task uses."""

from __future__ import annotations

import jsbsim

FT = 0.3048          # metres per foot
MODEL = "ah1s"

# Stick commands in the order collective, longitudinal cyclic, lateral cyclic, pedals.
STICKS = ("fcs/collective-cmd-norm", "fcs/elevator-cmd-norm",
          "fcs/aileron-cmd-norm", "fcs/rudder-cmd-norm")
STICK_LOW = (0.0, -1.0, -1.0, -1.0)
STICK_HIGH = (1.0, 1.0, 1.0, 1.0)

_AFCS_CHANNELS = ("roll", "pitch", "yaw", "altitude")

# JSBSim's debug level is a process-wide static: level 0 silences the banner and
# the load messages of every instance created afterwards.
jsbsim.FGJSBBase().debug_lvl = 0


def new_fdm(dt: float) -> jsbsim.FGFDMExec:
    """A fresh, silent FGFDMExec with the ``ah1s`` loaded, AFCS off and linear sticks.

    ``fcs/adj/collective-profile = 0`` and ``fcs/adj/center-sensitivity = 1``
    make every stick map linearly to blade pitch (the model's defaults shape a
    joystick). Terrain elevation is 0 ft so that the turbulence model uses its
    low-altitude branch.
    """
    fdm = jsbsim.FGFDMExec(None)
    fdm.set_debug_level(0)
    if not fdm.load_model(MODEL):
        raise RuntimeError(f"JSBSim could not load the {MODEL!r} model")
    fdm.set_dt(dt)
    fdm["fcs/adj/collective-profile"] = 0.0
    fdm["fcs/adj/center-sensitivity"] = 1.0
    for channel in _AFCS_CHANNELS:
        fdm[f"ap/afcs/{channel}-channel-active-norm"] = 0.0
    fdm["ic/terrain-elevation-ft"] = 0.0
    fdm["ic/lat-geod-deg"] = 0.0
    fdm["ic/long-gc-deg"] = 0.0
    return fdm


def node(fdm: jsbsim.FGFDMExec, name: str):
    """The property node ``name`` (faster to read and write than ``fdm[name]``)."""
    found = fdm.get_property_manager().get_node(name)
    if found is None:
        raise KeyError(f"JSBSim property {name!r} does not exist")
    return found
