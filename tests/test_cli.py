"""The racbot command line, in process: what a newcomer types first."""

from __future__ import annotations

import pytest


def test_racbot_version_and_the_scenario_list_exit_0(capsys):
    from importlib.metadata import version

    from racbot.client.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"racbot {version('racbot-rt')}"
    assert main(["scenario"]) == 0  # no name: the list, as --list
    assert "fig3a-setpoint" in capsys.readouterr().out
