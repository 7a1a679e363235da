# Franka Emika Panda (also the FR3's kinematics), from robosuite's MJCF. The worked example of
# README.md's "Any arm": right_hand is the flange body, z out of the flange.
name: panda
description: Franka Emika Panda, 7 DoF (robosuite's model)
model: {source: robosuite, name: panda}
flange: right_hand
sensor: {offset: [0.0, 0.0, 0.03], mass: 0.3}
handle: {offset: [0.0, 0.0, 0.16], mass: 0.35}
joints:
  # Franka's datasheet: 150 deg/s (joints 1-4), 180 deg/s (5-7); kept at a quarter for pHRI.
  velocity: [0.654, 0.654, 0.654, 0.654, 0.785, 0.785, 0.785]
# Home: handle down (ee x forward, z down) at protocol_origin, found by controller/reach.py's IK.
home: [0.0, -0.1958, 0.0, -2.0101, 0.0, 1.8143, 0.7859]
protocol_origin: [0.5, 0.0, 0.35]
workspace: {center: [0.0, 0.0, 0.333], min_radius: 0.25, max_radius: 0.85, min_z: 0.05}
servo: {kp: [3000, 3000, 3000, 3000, 1000, 1000, 1000], kv: [80, 80, 80, 80, 20, 20, 20]}
