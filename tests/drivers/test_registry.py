"""The lazy name → class registries: the class's module imported on first use, its base checked."""

from __future__ import annotations

import collections
import sys
from pathlib import Path

import pytest

from navkf.drivers.registry import lazy_class

_REGISTRY = {
    "ordered": ("collections", "OrderedDict"),
    "deque": ("collections", "deque"),
    "function": ("os.path", "join"),
    "absent": ("collections", "NoSuchClass"),
    "nomodule": ("navkf_no_such_module_anywhere", "Thing"),
}


def test_the_registered_subclass_of_the_base_is_returned() -> None:
    assert lazy_class(_REGISTRY, "ordered", dict) is collections.OrderedDict
    assert lazy_class(_REGISTRY, "ordered", collections.OrderedDict) is collections.OrderedDict


def test_a_class_that_is_not_a_subclass_of_the_base_is_a_type_error() -> None:
    with pytest.raises(TypeError) as caught:
        lazy_class(_REGISTRY, "deque", dict)
    assert str(caught.value) == "collections.deque is not a dict"


def test_something_that_is_not_a_class_is_a_type_error_naming_it() -> None:
    with pytest.raises(TypeError) as caught:
        lazy_class(_REGISTRY, "function", object)  # every class is an object: not a function
    assert str(caught.value) == "os.path.join is not a object"


def test_unknown_keys_and_missing_names_raise_what_they_are() -> None:
    with pytest.raises(KeyError):
        lazy_class(_REGISTRY, "Ordered", dict)  # keys are exact
    with pytest.raises(AttributeError, match="NoSuchClass"):
        lazy_class(_REGISTRY, "absent", dict)
    with pytest.raises(ModuleNotFoundError, match="navkf_no_such_module_anywhere"):
        lazy_class(_REGISTRY, "nomodule", dict)


def test_the_module_is_imported_on_first_use_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    name = "navkf_test_registry_probe"
    (tmp_path / f"{name}.py").write_text("class Probe(dict):\n    pass\n", "utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    registry = {"probe": (name, "Probe")}
    assert name not in sys.modules  # registering it imported nothing
    try:
        cls = lazy_class(registry, "probe", dict)
        assert name in sys.modules
        assert cls is sys.modules[name].Probe
        assert cls.__name__ == "Probe"
    finally:
        sys.modules.pop(name, None)
