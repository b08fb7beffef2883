"""mml_msgs_py: the rig's interface contract in code (names, QoS, frames, conversions, schemas)."""
from . import names  # noqa: F401
