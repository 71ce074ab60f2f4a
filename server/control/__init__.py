"""The fixed-rate teleoperation loop, differential inverse kinematics and the scripted expert."""
