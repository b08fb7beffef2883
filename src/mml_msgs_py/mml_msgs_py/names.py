"""Topic, service and frame names of the public interface (docs/interfaces.md).

The rig's names are relative (``mml/...``, as turtlesim's ``turtle1/cmd_vel``):
they resolve in the node's namespace, so ``--ros-args -r __ns:=/rig2`` moves
a whole rig to ``/rig2/mml/...`` and two rigs share a domain without a
single remap.  In the root namespace they are ``/mml/...``.  Two names stay
global on purpose: ``/clock`` (ROS time is one per domain: one swimmer owns
it, see the swimmer's ``publish_clock``) and ``/diagnostics`` (what
diagnostic aggregators read; each status names its node).
"""

FIELD = "mml/field"                 # geometry_msgs/msg/Vector3, tesla, world frame
FIELD_SAMPLES = "mml/field/samples" # trajectory_msgs/msg/JointTrajectory: stamped samples (lockstep)
FRAME = "mml/frame"                 # sensor_msgs/msg/TimeReference: the swimmer's lockstep frames
SEGMENTS = "mml/segments"           # geometry_msgs/msg/PoseArray
HEAD_ODOM = "mml/head/odom"         # nav_msgs/msg/Odometry
MARKERS = "mml/markers"             # visualization_msgs/msg/MarkerArray
HEADING = "mml/heading"             # std_msgs/msg/Float64, rad
HEADING_STAMPED = "mml/heading/stamped"  # geometry_msgs/msg/Vector3Stamped: unit axis, answers odometry
WAYPOINTS = "mml/waypoints"         # nav_msgs/msg/Path
CLOCK = "/clock"                     # rosgraph_msgs/msg/Clock
DIAGNOSTICS = "/diagnostics"         # diagnostic_msgs/msg/DiagnosticArray

RESET = "mml/reset"                 # std_srvs/srv/Trigger
PAUSE = "mml/pause"                 # std_srvs/srv/SetBool
STEP = "mml/step"                   # std_srvs/srv/Trigger: advance step_s while paused

STATUS = "mml/controller/status"      # diagnostic_msgs/msg/DiagnosticStatus, latched
# every node's heartbeat and state (latched, STATUS_HZ of wall time: status.py)
SWIMMER_STATUS = "mml/swimmer/status"     # diagnostic_msgs/msg/DiagnosticStatus
GENERATOR_STATUS = "mml/field/status"     # diagnostic_msgs/msg/DiagnosticStatus
DESIGN = "mml/swimmer/design"       # std_msgs/msg/String (JSON), latched: what the swimmer is
WAVEFORM = "mml/field/waveform"     # std_msgs/msg/String (JSON), latched: the generator's settings
# with a coil model (the generator's coil_model): what the coils do
COIL_SETPOINTS = "mml/coils/setpoints"  # sensor_msgs/msg/JointState: current setpoints (effort, A)
COIL_CURRENTS = "mml/coils/currents"    # sensor_msgs/msg/JointState: actual currents (effort, A)
FIELD_PRODUCED = "mml/field/produced"   # sensor_msgs/msg/MagneticField: the field they make (T)

# joint names of the field samples (tesla, world frame)
FIELD_JOINTS = ("bx", "by", "bz")

WORLD_FRAME = "world"
HEAD_FRAME = "head"

TOPIC_TYPES = {
    FIELD: "geometry_msgs/msg/Vector3",
    FIELD_SAMPLES: "trajectory_msgs/msg/JointTrajectory",
    FRAME: "sensor_msgs/msg/TimeReference",
    HEADING_STAMPED: "geometry_msgs/msg/Vector3Stamped",
    SEGMENTS: "geometry_msgs/msg/PoseArray",
    HEAD_ODOM: "nav_msgs/msg/Odometry",
    MARKERS: "visualization_msgs/msg/MarkerArray",
    HEADING: "std_msgs/msg/Float64",
    WAYPOINTS: "nav_msgs/msg/Path",
    STATUS: "diagnostic_msgs/msg/DiagnosticStatus",
    SWIMMER_STATUS: "diagnostic_msgs/msg/DiagnosticStatus",
    GENERATOR_STATUS: "diagnostic_msgs/msg/DiagnosticStatus",
    DESIGN: "std_msgs/msg/String",
    WAVEFORM: "std_msgs/msg/String",
    COIL_SETPOINTS: "sensor_msgs/msg/JointState",
    COIL_CURRENTS: "sensor_msgs/msg/JointState",
    FIELD_PRODUCED: "sensor_msgs/msg/MagneticField",
    CLOCK: "rosgraph_msgs/msg/Clock",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}


def resolve(name: str, namespace: str = "/") -> str:
    """The absolute name a node in ``namespace`` uses for ``name``."""
    if name.startswith("/"):
        return name
    ns = "/" + namespace.strip("/")
    return (ns.rstrip("/") + "/" + name) if ns != "/" else "/" + name


def is_token(name: str) -> bool:
    """A valid ROS 2 name token (one path element of a topic or namespace):
    letters, digits and underscores, not starting with a digit, no '__'."""
    import re
    return bool(re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name or "")) and "__" not in name
