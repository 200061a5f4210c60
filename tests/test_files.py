"""Writing outputs: regular files only, links written through, umask honoured, every error names its path.

The command-line cases check the policy end to end: an output never replaces a device
node, a FIFO or one of the command's own inputs, each output is written independently,
and ``--json -`` writes the JSON to standard output.
"""

from __future__ import annotations

import errno
import json
import os
import stat
import tempfile

import pytest

from casadi_codesign import files
from casadi_codesign.cli.main import main
from casadi_codesign.errors import OutputError, ParameterError

THETA = "45,135,225,315"


@pytest.fixture
def umask():
    """Set the umask for one test and restore it afterwards."""
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask: int) -> None:
        os.umask(mask)

    yield set_mask
    os.umask(old)


def test_fifo_target_is_refused_and_left_alone(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match="FIFO"):
        files.atomic_write_bytes(fifo, b"x")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_link_to_a_device_is_refused_and_the_device_left_alone(tmp_path):
    link = tmp_path / "null"
    link.symlink_to("/dev/null")
    with pytest.raises(OutputError, match="character device") as info:
        files.write_json_atomic(link, {"a": 1})
    assert "/dev/null" in str(info.value) and str(link) in str(info.value)
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode) and link.is_symlink()


def test_folder_target_is_refused(tmp_path):
    with pytest.raises(OutputError, match="a folder"):
        files.atomic_write_bytes(tmp_path, b"x")


def test_symbolic_link_is_written_through(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real.name)
    files.write_json_atomic(link, {"a": 1})
    assert link.is_symlink() and json.loads(real.read_text()) == {"a": 1}
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to("made-by-the-write.json")
    files.atomic_write_bytes(dangling, b"new")
    assert dangling.is_symlink() and (tmp_path / "made-by-the-write.json").read_bytes() == b"new"


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_honour_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    path = files.atomic_write_bytes(tmp_path / "out.csv", b"x")
    assert stat.S_IMODE(os.stat(path).st_mode) == mode


def test_a_replaced_file_keeps_its_permissions(tmp_path, umask):
    umask(0o077)
    path = tmp_path / "out.json"
    path.write_text("old")
    path.chmod(0o640)
    files.write_json_atomic(path, [1])
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o640 and json.loads(path.read_text()) == [1]


def _full_disk(monkeypatch, full_dir):
    """Make every output's temporary file in ``full_dir`` fail as on a full disk (the path checks still pass)."""
    real = tempfile.mkstemp

    def mkstemp(*args, dir=None, suffix=None, **kwargs):
        if suffix == ".tmp" and os.path.realpath(dir) == os.path.realpath(full_dir):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(*args, dir=dir, suffix=suffix, **kwargs)

    monkeypatch.setattr(files.tempfile, "mkstemp", mkstemp)


def test_a_full_disk_error_names_the_path(tmp_path, monkeypatch):
    _full_disk(monkeypatch, tmp_path)
    with pytest.raises(OutputError, match="no space left on device") as info:
        files.atomic_write_bytes(tmp_path / "x.png", b"x")
    assert str(tmp_path / "x.png") in str(info.value)
    assert list(tmp_path.iterdir()) == []


def _payload_file(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(
        '[payload]\nname = "box"\nvertices = [[0,0],[0.6,0],[0.6,0.5],[0,0.5]]\nthickness = 0.02\n'
        "mass = 0.9\nmodules = 4\n"
    )
    return p


def test_cli_refuses_to_overwrite_its_payload(tmp_path, capsys):
    p = _payload_file(tmp_path)
    before = p.read_text()
    assert main(["evaluate", "--payload", str(p), "--theta-deg", THETA, "--json", str(p)]) == 2
    err = capsys.readouterr().err
    assert "--payload" in err and "destroy" in err and len(err.strip().splitlines()) == 1
    assert p.read_text() == before


def test_cli_refuses_the_same_path_for_two_outputs(tmp_path, capsys):
    out = tmp_path / "x.png"
    assert main(["evaluate", "--theta-deg", THETA, "--json", str(out), "--plot", str(out)]) == 2
    assert "--plot and --json are the same file" in capsys.readouterr().err
    assert not out.exists()


def test_cli_refuses_a_device_output(tmp_path, capsys):
    link = tmp_path / "dev.json"
    link.symlink_to("/dev/null")
    assert main(["evaluate", "--theta-deg", THETA, "--json", str(link)]) == 2
    assert "character device" in capsys.readouterr().err
    assert link.is_symlink()


def test_study_export_refuses_to_overwrite_the_study_file(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text('[study]\nname = "s"\n[grid]\nmodules = [3]\npayload = ["panel-c"]\n')
    before = study.read_text()
    assert main(["study", "export", str(study), "--csv", str(study)]) == 2
    assert "FILE" in capsys.readouterr().err
    assert study.read_text() == before


@pytest.mark.parametrize("option", ["--json", "--plot"])
def test_cli_refuses_an_empty_output_path(option, capsys):
    assert main(["evaluate", "--theta-deg", THETA, option, ""]) == 2
    assert "is not a file name" in capsys.readouterr().err


def test_study_export_csv_empty_is_one_line(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text('[study]\nname = "s"\n[grid]\nmodules = [3]\npayload = ["panel-c"]\n')
    assert main(["study", "export", str(study), "--csv", ""]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_json_dash_writes_to_standard_output(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--theta-deg", THETA, "--json", "-"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["modules"] == 4
    assert "layout evaluation" in err and "standard output" in err
    assert not (tmp_path / "-").exists()


def test_plot_is_written_in_the_format_its_suffix_names(tmp_path, capsys):
    pdf, svg = tmp_path / "p.pdf", tmp_path / "p.svg"
    assert main(["evaluate", "--theta-deg", THETA, "--plot", str(pdf)]) == 0
    assert main(["evaluate", "--theta-deg", THETA, "--plot", str(svg)]) == 0
    assert pdf.read_bytes()[:5] == b"%PDF-" and b"<svg" in svg.read_bytes()[:400]
    assert main(["evaluate", "--theta-deg", THETA, "--plot", str(tmp_path / "p.gif")]) == 2
    assert "figure format" in capsys.readouterr().err


def test_outputs_are_written_independently(tmp_path, capsys, monkeypatch):
    full = tmp_path / "full"
    full.mkdir()
    _full_disk(monkeypatch, full)
    ok = tmp_path / "ok.json"
    assert main(["evaluate", "--theta-deg", THETA, "--plot", str(full / "p.png"), "--json", str(ok)]) == 2
    err = capsys.readouterr().err
    assert json.loads(ok.read_text())["modules"] == 4
    assert str(full / "p.png") in err and "no space left on device" in err
    assert len(err.strip().splitlines()) == 1


def test_output_check_refuses_a_fifo_before_computing(tmp_path):
    from casadi_codesign.checks import check_output_file

    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    with pytest.raises(ParameterError, match="--csv: .*FIFO"):
        check_output_file(fifo, "--csv")
