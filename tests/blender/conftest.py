"""Fixtures for the headless Blender tests: the built extension zip, and a temporary Blender
user folder with that zip installed through bpy.ops.extensions.package_install_files."""

from __future__ import annotations

import importlib.util
import zipfile

import pytest
from _harness import run_bpy, weights_kind

HAVE_BPY = importlib.util.find_spec("bpy") is not None


def pytest_report_header(config):
    return f"tests/blender: Copilot weights: {weights_kind()}"


@pytest.fixture(scope="session", autouse=True)
def copilot_weights(tmp_path_factory):
    """While no trained weights ship, every subprocess gets untrained ones of the shipped
    architecture through $GNOCHI_WEIGHTS (the real Copilot code runs end to end)."""
    import os

    kind = weights_kind()
    if kind != "random":
        yield kind
        return
    from _random_weights import write_random_weights

    folder = write_random_weights(tmp_path_factory.mktemp("random_weights"))
    saved = os.environ.get("GNOCHI_WEIGHTS")
    os.environ["GNOCHI_WEIGHTS"] = str(folder)
    os.environ["GNOCHI_TEST_RANDOM_WEIGHTS"] = "1"
    try:
        yield kind
    finally:
        os.environ.pop("GNOCHI_TEST_RANDOM_WEIGHTS", None)
        if saved is None:
            os.environ.pop("GNOCHI_WEIGHTS", None)
        else:
            os.environ["GNOCHI_WEIGHTS"] = saved


def pytest_collection_modifyitems(config, items):
    skip = pytest.mark.skip(reason="needs the bpy module (pip install bpy==5.0.1)")
    for item in items:
        if "blender" in item.keywords and not HAVE_BPY:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory):
    from gnochi_core.cli.blender_build import build_extension

    out = tmp_path_factory.mktemp("extension")
    result = build_extension(out)
    assert zipfile.is_zipfile(result.zip)
    return result


@pytest.fixture(scope="session")
def installed_user_dir(tmp_path_factory, extension_zip):
    """A Blender user folder with the extension installed (and the install checked)."""
    if not HAVE_BPY:
        pytest.skip("needs the bpy module")
    user = tmp_path_factory.mktemp("blender_user")
    work = tmp_path_factory.mktemp("install")
    body = f"""
    import time
    t0 = time.perf_counter()
    r = bpy.ops.extensions.package_install_files(
        filepath={str(extension_zip.zip)!r}, repo="user_default", enable_on_install=True)
    RESULT["install"] = sorted(r)
    RESULT["seconds"] = time.perf_counter() - t0
    RESULT["enabled"] = ADDON in bpy.context.preferences.addons
    import gnochi_core
    RESULT["gnochi_core"] = gnochi_core.__file__
    """
    res = run_bpy(body, user, work, enable=False)
    assert res["install"] == ["FINISHED"], res
    assert res["enabled"], res
    res["user_dir"] = user
    return res


@pytest.fixture(scope="session")
def d_weights(tmp_path_factory):
    """A weights folder of the shipped variant d alone (prior, cVAE b, CapFix; no labels):
    for the tests of the add-on's mechanics (the slider, keys, undo, Rigify), whose bounds
    were set on (d)'s decoder; variant e's slider is measured in docs/results.md."""
    import shutil

    from gnochi_core.models.loader import default_weights_dir

    folder = tmp_path_factory.mktemp("d_weights")
    for name in ("prior.npz", "cvae.npz", "capfix.npz"):
        shutil.copy(default_weights_dir() / name, folder / name)
    return folder
