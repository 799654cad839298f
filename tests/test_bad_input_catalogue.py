"""Every command against every bad cloud of tests/bad_inputs.py: one line naming the file, exit 1, no traceback,
no output file.

In-process (``thicklayer.cli.main``, as tests/test_cli.py does); every entry is refused while the cloud is
read, so the whole table through all seven commands takes seconds.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from bad_inputs import BAD_INPUTS, BadInput
from test_cli import one_error_line, run

from thicklayer import cli
from thicklayer.core.io import read_cloud
from thicklayer.errors import InputError

#: command -> its arguments after the cloud (outputs under OUT).
COMMANDS = {
    "info": [],
    "slice": ["-o", "{out}/c.json", "--layer-height", "10"],
    "build": ["-o", "{out}/p.step", "--layer-height", "10", "--stl", "{out}/p.stl"],
    "preview": ["-o", "{out}/preview", "--layer-height", "10"],
    "sheets": ["-o", "{out}/sheets", "--layer-height", "10"],
    "gcode": ["-o", "{out}/g", "--layer-height", "10"],
    "assembly": ["-o", "{out}/p.step", "--layer-height", "10", "--split"],
}


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if not p.is_dir())


@pytest.mark.parametrize("bad", BAD_INPUTS, ids=lambda b: b.name)
def test_the_library_refuses_it(tmp_path, bad: BadInput):
    """read_cloud gives the catalogue's message as a one-line InputError that starts with the file."""
    path = bad.make(tmp_path)
    with pytest.raises(InputError) as exc:
        read_cloud(path)
    msg = str(exc.value)
    assert bad.needle in msg and msg.startswith(str(path)) and "\n" not in msg, msg
    assert "(hint: " in msg


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_refuses_every_bad_input(capsys, tmp_path, command):
    """All entries through one command (one test per command keeps the report short; a failure names the entry)."""
    failures = []
    for i, bad in enumerate(BAD_INPUTS):
        here = tmp_path / f"{i:02d}"
        (here / "in").mkdir(parents=True)
        out = here / "out"
        out.mkdir()
        path = bad.make(here / "in")
        before = _files(here / "in")
        argv = [command, str(path), *(a.format(out=out) for a in COMMANDS[command])]
        rc, stdout, err = run(capsys, *argv)
        try:
            line = one_error_line(err)
            assert rc == cli.EXIT_CODES["input"], f"exit {rc}"
            assert bad.needle in line and str(path) in line, line
            assert "Traceback" not in err and stdout == "", stdout
            assert _files(out) == [], f"wrote {_files(out)}"
            assert _files(here / "in") == before, "changed the input folder"
        except AssertionError as exc:
            failures.append(f"{bad.name}: {exc}")
    assert not failures, "\n".join(failures)
