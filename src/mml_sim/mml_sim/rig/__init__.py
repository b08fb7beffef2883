"""The rig's swimmer without ROS (no rclpy): simulated clock, input, events,
outputs (:mod:`.sim`), what the swimmer node runs."""

from .sim import MAX_STEPS, Frame, Markers, Odometry, State, SwimmerSim, body_state

__all__ = ["State", "Odometry", "Frame", "Markers", "SwimmerSim", "MAX_STEPS", "body_state"]
