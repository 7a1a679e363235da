"""Control science and the headless controller process.

Robot model, plant, admittance, interpretation, strategies, virtual subjects, the loop and its
Zenoh node.
"""
