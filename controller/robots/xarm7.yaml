# UFactory xArm7, from robosuite's MJCF (its own "ee" site is replaced by the handle's).
name: xarm7
description: UFactory xArm7, 7 DoF (robosuite's model)
model: {source: robosuite, name: xarm7}
flange: right_hand
sensor: {offset: [0.0, 0.0, 0.03], mass: 0.3}
handle: {offset: [0.0, 0.0, 0.16], mass: 0.35}
joints:
  velocity: [0.628, 0.628, 0.628, 0.628, 0.838, 0.838, 0.838]
# Home: handle down (ee x forward, z down) at protocol_origin, found by controller/reach.py's IK.
home: [-0.0956, -0.0871, 0.0921, 1.1088, 0.0086, 1.1955, 3.1347]
protocol_origin: [0.45, 0.0, 0.25]
workspace: {center: [0.0, 0.0, 0.267], min_radius: 0.2, max_radius: 0.85, min_z: 0.05}
