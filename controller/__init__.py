"""Control science and the headless controller process: robot, plant, admittance, strategies, loop, Zenoh node."""
