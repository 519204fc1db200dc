"""Pose prior, cVAE and CapFix: numpy inference here, torch training in `train/`.

Inference (numpy only, runs inside Blender)::

    from gnochi_core.models.loader import load_models
    m = load_models()                      # the shipped weights (variant d: cVAE + CapFix)
    theta_r, r_r, t_r = m.react(theta_c_6d, z)   # (..., 23, 6), (..., 6), (..., 3)

See `loader` for the weights folder layout and `weights_io` for the file format. Modules whose
names end in ``_torch``, `losses` and everything in `train/` need torch (the ``[train]`` extra).
"""
