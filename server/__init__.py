"""The console process: Zenoh client of the controller, trial manager, recorder wiring."""
