"""An optional dependency counts as installed only if it imports; else the error names the extra."""

import pytest

from fleet import extras
from fleet.errors import FleetError


def test_a_package_that_is_found_but_fails_to_import_is_not_installed(tmp_path, monkeypatch):
    broken = tmp_path / "brokenpkg"
    broken.mkdir()
    (broken / "__init__.py").write_text("raise ImportError('its native library will not load')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(extras.EXTRAS, "brokenpkg", (("view",), "broken-pkg"))
    assert extras.installed("json")
    assert not extras.installed("brokenpkg")
    with pytest.raises(FleetError, match=r"the view needs the `view` extra \(broken-pkg"):
        extras.require("brokenpkg", "the view")
