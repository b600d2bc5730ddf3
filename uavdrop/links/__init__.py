"""Links: MAVLink (ArduPilot, PX4), the Arduino protocol and link, gripper backends, GCS
reporting: the only wire code."""
