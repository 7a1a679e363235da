"""viser panels of the console: dashboard, scene, plots, subject view, NASA TLX form."""
