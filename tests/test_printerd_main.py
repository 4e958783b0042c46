"""The ``printerd`` dispatcher: a command whose module cannot be imported leaves the others working."""

from __future__ import annotations

import pytest

from printerd import main as m


def test_a_missing_command_module_is_reported_when_used_and_others_still_parse(monkeypatch, capsys):
    monkeypatch.setitem(m.SUBCOMMANDS, "ghost", "printerd.no_such_module:add_parser")
    assert m.main(["ghost", "--anything", "x"]) == 1
    err = capsys.readouterr().err
    assert err == "printerd ghost: unavailable: ModuleNotFoundError: No module named 'printerd.no_such_module'\n"
    with pytest.raises(SystemExit) as exc:
        m.main(["cups", "--help"])
    assert exc.value.code == 0
    assert "install" in capsys.readouterr().out
