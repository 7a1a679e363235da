# The Kinova Jaco-2 j2s7s300 of the paper: the project's own model (controller/robot.py), with
# its wrist F/T sensor, handle, joint limits and velocity servos built in. The default arm.
name: jaco2
description: Kinova Jaco-2 j2s7s300, 7 DoF, spherical wrist (the paper's arm)
model: {source: project, name: jaco2}
home: [3.1836, 3.5687, -0.0293, 1.5486, 0.0135, 4.2633, 3.1511]
protocol_origin: [0.45, 0.0, 0.25]
workspace: {center: [0.0, 0.0, 0.2755], min_radius: 0.25, max_radius: 0.85, min_z: 0.05}
max_force: 60.0
max_speed: 0.5
