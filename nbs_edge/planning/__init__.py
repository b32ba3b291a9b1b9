"""Candidate camera poses, Gen3 kinematics and IK feasibility."""
