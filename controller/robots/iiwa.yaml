# KUKA LBR iiwa 14 R820, from robosuite's MJCF.
name: iiwa
description: KUKA LBR iiwa 14 R820, 7 DoF (robosuite's model)
model: {source: robosuite, name: iiwa}
flange: right_hand
sensor: {offset: [0.0, 0.0, 0.03], mass: 0.3}
handle: {offset: [0.0, 0.0, 0.16], mass: 0.35}
joints:
  # KUKA's datasheet: 85-135 deg/s; kept at 36-48 deg/s for pHRI, as the Jaco-2's.
  velocity: [0.628, 0.628, 0.628, 0.628, 0.838, 0.838, 0.838]
# Home: handle down (ee x forward, z down) at protocol_origin, found by controller/reach.py's IK.
home: [0.0, 0.3912, 0.0, -1.2918, 0.0, 1.4586, 0.0]
protocol_origin: [0.55, 0.0, 0.35]
workspace: {center: [0.0, 0.0, 0.36], min_radius: 0.25, max_radius: 0.95, min_z: 0.05}
