# The paper's straight-line protocol (section 4.B): a periodic line along the robot's Y axis,
# two assistive cycles then one resistive cycle. Positions in the robot base frame [m].
name: straight_line
description: >-
  Periodic straight line along Y in front of the robot, 0.4 m long, one back-and-forth per cycle:
  move with the robot for two cycles, then resist it for one.
path:
  kind: line
  start: [0.45, -0.20, 0.25]
  end: [0.45, 0.20, 0.25]
period: 10.0
cycles: [assist, assist, resist]
settle: 2.0
reference_mode: timed
