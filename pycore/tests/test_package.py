"""The pure-Python layer: public names, docstrings, submodules, typing files."""

import importlib
import inspect
from pathlib import Path

import numpy as np
import pytest

import edgeslam2


def public_members(obj):
    for name, member in vars(obj).items():
        if not name.startswith("_") and (callable(member) or isinstance(member, property) or inspect.isdatadescriptor(member)):
            yield name, member


def test_every_public_name_is_documented():
    assert edgeslam2.__doc__ and len(edgeslam2.__doc__) > 200
    undocumented = []
    for name in edgeslam2.__all__:
        value = getattr(edgeslam2, name)
        if name == "__version__":
            assert isinstance(value, str) and value.count(".") == 2
            continue
        if not (value.__doc__ or "").strip():
            undocumented.append(name)
        if inspect.isclass(value):
            for member_name, member in public_members(value):
                if not (member.__doc__ or "").strip():
                    undocumented.append(f"{name}.{member_name}")
    for name in edgeslam2.features.__all__:
        if not (getattr(edgeslam2.features, name).__doc__ or "").strip():
            undocumented.append(f"features.{name}")
    assert not undocumented, undocumented


def test_submodules_import_by_name():
    from edgeslam2.features import extract, match

    assert callable(extract) and callable(match)
    assert importlib.import_module("edgeslam2.features") is edgeslam2.features
    codec = importlib.import_module("edgeslam2.codec")
    assert callable(codec.encode) and callable(codec.decode)


def test_features_wrapper_passes_settings_through():
    image = edgeslam2.synthetic("warehouse-loop", frames=2).frame(0)
    kp, desc = edgeslam2.features.extract(image, n_features=300, n_levels=4)
    native_kp, native_desc = edgeslam2._native.features.extract(image, 300, 1.2, 4)
    np.testing.assert_array_equal(kp, native_kp)
    np.testing.assert_array_equal(desc, native_desc)
    assert len(kp) <= 300 and kp[:, 4].max() <= 3
    matches = edgeslam2.features.match(desc, desc, ratio=1.0, cross_check=True)
    np.testing.assert_array_equal(matches[:, 0], matches[:, 1])
    assert (matches[:, 2] == 0).all() and len(matches) >= 0.9 * len(desc)
    with pytest.raises(ValueError):
        edgeslam2.features.match(desc, desc, ratio=0.0)


def test_typing_files_ship_with_the_package():
    package = Path(edgeslam2.__file__).parent
    assert (package / "py.typed").is_file()
    stub = (package / "_native.pyi").read_text()
    compile(stub, "_native.pyi", "exec")
    for name in ("Sequence", "SyntheticSequence", "Tracker", "TrackResult", "load_sequence", "ate", "tum_rows"):
        assert f" {name}" in stub
