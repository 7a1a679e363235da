# The paper's rehabilitation-inspired 3D path (section 4.D): an upper-limb PNF D2
# flexion/extension diagonal, built from the sample wrist recording protocols/paths/pnf_d2_wrist.csv
# with: phri pnf csv protocols/paths/pnf_d2_wrist.csv --transform=2.3,0,0.64,-100,0,90 --window 45
#       --out protocols/paths/pnf_d2.yaml
# One lap of the closed path (1.07 m) per cycle.
name: pnf_d2
description: >-
  PNF D2 flexion/extension diagonal of the right arm, from a wrist trajectory relative to the hip:
  move with the robot for two laps, then resist it for one.
path:
  kind: file
  file: paths/pnf_d2.yaml
period: 15.0
cycles: [assist, assist, resist]
settle: 3.0
reference_mode: timed
