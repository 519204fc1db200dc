"""glTF 2.0 binary (.glb) export with numpy and the standard library alone.

glTF's frame is SMPL's (metres, +Y up, the asset's front faces +Z, left = +X), so vertices go
out unchanged; Blender's and other importers convert to their own frame. One node, mesh and
material per body: POSITION (with min/max), smooth NORMAL, uint32 indices, and a
pbrMetallicRoughness material whose baseColorFactor is the body's colour in linear light.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from gnochi_core.render.mesh import as_meshes, srgb_to_linear, vertex_normals
from gnochi_core.util.files import atomic_write_bytes

GLB_MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
FLOAT, UINT32 = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def glb_bytes(meshes, generator: str = "gnochi_core.render.glb") -> bytes:
    """The .glb file for `meshes` (see `gnochi_core.render.mesh`) as bytes."""
    meshes = as_meshes(meshes)
    blob = bytearray()
    views, accessors, gl_meshes, nodes, materials = [], [], [], [], []

    def add(array: np.ndarray, target: int, component: int, kind: str, minmax: bool = False):
        offset = len(blob)
        raw = array.tobytes()
        blob.extend(_pad(raw, b"\x00"))
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(raw), "target": target})
        acc = {
            "bufferView": len(views) - 1,
            "componentType": component,
            "count": int(array.shape[0] if kind != "SCALAR" else array.size),
            "type": kind,
        }
        if minmax:
            acc["min"] = [float(x) for x in array.min(0)]
            acc["max"] = [float(x) for x in array.max(0)]
        accessors.append(acc)
        return len(accessors) - 1

    for i, m in enumerate(meshes):
        if len(m.vertices) == 0 or len(m.faces) == 0:
            raise ValueError(f"mesh {i} ({m.name!r}) is empty: glTF needs vertices and faces")
        pos = np.ascontiguousarray(m.vertices, dtype="<f4")
        nrm = np.ascontiguousarray(vertex_normals(m.vertices, m.faces), dtype="<f4")
        idx = np.ascontiguousarray(m.faces.reshape(-1), dtype="<u4")
        a_pos = add(pos, ARRAY_BUFFER, FLOAT, "VEC3", minmax=True)
        a_nrm = add(nrm, ARRAY_BUFFER, FLOAT, "VEC3")
        a_idx = add(idx, ELEMENT_ARRAY_BUFFER, UINT32, "SCALAR")
        rgb = [float(x) for x in srgb_to_linear(m.color[:3])]
        material = {
            "name": m.name,
            "pbrMetallicRoughness": {
                "baseColorFactor": rgb + [float(m.color[3])],
                "metallicFactor": 0.0,
                "roughnessFactor": 0.7,
            },
            "doubleSided": True,
        }
        if m.color[3] < 1.0:
            material["alphaMode"] = "BLEND"
        materials.append(material)
        gl_meshes.append(
            {
                "name": m.name,
                "primitives": [
                    {
                        "attributes": {"POSITION": a_pos, "NORMAL": a_nrm},
                        "indices": a_idx,
                        "material": i,
                        "mode": 4,
                    }
                ],
            }
        )
        nodes.append({"name": m.name, "mesh": i})

    doc = {
        "asset": {"version": "2.0", "generator": generator},
        "scene": 0,
        "scenes": [{"nodes": list(range(len(nodes)))}],
        "nodes": nodes,
        "meshes": gl_meshes,
        "materials": materials,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)}],
    }
    js = _pad(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
    binary = bytes(blob)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return b"".join(
        [
            struct.pack("<III", GLB_MAGIC, 2, total),
            struct.pack("<II", len(js), CHUNK_JSON),
            js,
            struct.pack("<II", len(binary), CHUNK_BIN),
            binary,
        ]
    )


def write_glb(path: str | Path, meshes) -> Path:
    """Write `meshes` (a list of dicts/objects with vertices (V, 3), faces (F, 3), color RGBA
    0..1 sRGB, name) to `path` as glTF 2.0 binary, atomically. Returns the path."""
    return atomic_write_bytes(path, glb_bytes(meshes))
