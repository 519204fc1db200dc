"""GNOCHI pose copilot for Blender 4.2+: generate close, collision-free reaction poses.

3D Viewport > Sidebar (N) > GNOCHI. The pose math and the networks are `gnochi_core` (bundled
as a pure-Python wheel; numpy comes with Blender); `bridge` (with `controls` for a Rigify rig's
controls) is the only code that reads or writes bpy poses. `batch.py` is the headless batch
script (see its docstring).
"""

from __future__ import annotations

import bpy

from . import bridge, operators, panels, properties, session

classes = (*properties.classes, *operators.classes, *panels.classes)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    properties.register_pointers()


def unregister():
    properties.unregister_pointers()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
    session.clear()
    bridge.clear_caches()
