# Kinova Gen3 7-DoF, from robosuite's MJCF (folder kinova3). Joints 1, 3, 5 and 7 are
# continuous on the real arm: they get ±2π here.
name: gen3
description: Kinova Gen3, 7 DoF (robosuite's model kinova3)
model: {source: robosuite, name: kinova3}
flange: right_hand
sensor: {offset: [0.0, 0.0, 0.03], mass: 0.3}
handle: {offset: [0.0, 0.0, 0.16], mass: 0.35}
joints:
  # Kinova's limits: 1.39 rad/s (joints 1-4), 1.22 rad/s (5-7); kept near half for pHRI.
  velocity: [0.628, 0.628, 0.628, 0.628, 0.838, 0.838, 0.838]
# Home: handle down (ee x forward, z down) at protocol_origin, found by controller/reach.py's IK.
home: [-0.0092, 0.4565, 3.1625, -1.1301, -0.0092, -1.5551, 1.5805]
protocol_origin: [0.5, 0.0, 0.3]
workspace: {center: [0.0, 0.0, 0.28], min_radius: 0.2, max_radius: 0.9, min_z: 0.05}
