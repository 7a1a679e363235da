"""Protocol files and their loaders: cycles, modes, paths, PNF path import."""
