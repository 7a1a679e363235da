# The paper's straight-line protocol (section 4.B): a periodic line along the robot's Y axis,
# two assistive cycles then one resistive cycle. Positions relative to the robot's home point
# (origin: home; the robot description's protocol_origin), so the one file serves every arm: on
# the Jaco-2 the line runs from (0.45, -0.20, 0.25) to (0.45, 0.20, 0.25) m in the base frame.
name: straight_line
description: >-
  Periodic straight line along Y in front of the robot, 0.4 m long, one back-and-forth per cycle:
  move with the robot for two cycles, then resist it for one.
origin: home
path:
  kind: line
  start: [0.0, -0.20, 0.0]
  end: [0.0, 0.20, 0.0]
period: 10.0
cycles: [assist, assist, resist]
settle: 2.0
reference_mode: timed
