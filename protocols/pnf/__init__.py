"""PNF paths from recorded wrist positions: read, transform, smooth, resample, validate.

The pipeline (section 4.D of the paper) turns a recorded wrist trajectory into the closed,
periodic reference path the controller follows:

1. :func:`load_wrist_csv` reads wrist positions in the camera frame (units m, cm or mm);
2. :class:`CameraTransform` maps them into the robot base frame (z up, metres);
3. :class:`Placement` optionally scales the motion about its centre and moves that centre
   (to fit a human's reach into the arm's workspace);
4. a Savitzky-Golay filter (:class:`SmoothingParams`) removes pose-estimation noise;
5. the smoothed trajectory is closed smoothly and resampled into ``N`` points equally spaced
   by arc length (:func:`resample_closed`);
6. the result is validated (finite, enough points, inside the :class:`~data.config.Workspace`,
   no jumps) and returned as a :class:`~data.config.PointsPath` with its provenance.

:func:`build_pnf_path` runs steps 2-6 and is what the console and the CLI call;
:func:`pnf_path_from_file` adds step 1. Every user-facing failure is a :class:`PnfError`
whose message says what is wrong and where. No Zenoh, no viser: numpy, scipy, pydantic only.
"""
