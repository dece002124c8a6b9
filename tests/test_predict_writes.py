"""`tcp predict` never replaces a file it did not write (issue 27, item 6).

``--out FILE`` and ``--overlay DIR`` refuse, with one line and before anything is predicted, a file that is
there and that tcp predict did not write, unless ``--overwrite``; tcp knows what it wrote from the manifest
``.tcp-outputs.json`` it keeps beside its outputs. Overlay names keep the source's extension (``a.jpg.png``),
so ``a.jpg`` and ``a.png`` in one folder get two overlays.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import pytest

from tcp.online.predict import main

FIXTURES = Path(__file__).parent / "fixtures"
MODEL = FIXTURES / "models" / "tcp.gated_model-1-predictor.npz"
sys.path.insert(0, str(FIXTURES))
import make_models  # noqa: E402  (the fixtures' own generator: synthetic_image)

MANIFEST = ".tcp-outputs.json"


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """A folder holding a.jpg and a.png (two different images of the model's camera)."""
    folder = tmp_path_factory.mktemp("imgs")
    cv2.imwrite(str(folder / "a.jpg"), cv2.cvtColor(make_models.synthetic_image(seed=0), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "a.png"), cv2.cvtColor(make_models.synthetic_image(seed=1), cv2.COLOR_RGB2BGR))
    return folder


def predict(*args) -> int:
    return main(["--model", str(MODEL), *map(str, args), "--no-progress"])


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("tcp predict: error: "), err
    return err


def test_overlays_keep_the_source_extension_and_do_not_collide(images, tmp_path, capsys):
    overlay = tmp_path / "ov"
    assert predict(images, "--overlay", overlay) == 0
    assert sorted(p.name for p in overlay.iterdir() if p.name != MANIFEST) == ["a.jpg.png", "a.png.png"]
    assert (overlay / "a.jpg.png").read_bytes() != (overlay / "a.png.png").read_bytes()


def test_overlay_refuses_a_users_file_unless_overwrite(images, tmp_path, capsys):
    overlay = tmp_path / "ov"
    overlay.mkdir()
    mine = overlay / "a.jpg.png"
    mine.write_bytes(b"my good picture")
    assert predict(images, "--overlay", overlay) == 1
    err = one_line(capsys)
    assert str(mine) in err and "--overwrite" in err, err
    assert mine.read_bytes() == b"my good picture"
    assert sorted(p.name for p in overlay.iterdir()) == ["a.jpg.png"]  # nothing written before the refusal
    assert predict(images, "--overlay", overlay, "--overwrite") == 0
    assert mine.read_bytes() != b"my good picture"


def test_out_refuses_a_users_file_unless_overwrite(images, tmp_path, capsys):
    out = tmp_path / "good1.csv"
    out.write_text("my own table\n")
    assert predict(images, "--out", out) == 1
    err = one_line(capsys)
    assert str(out) in err and "--overwrite" in err, err
    assert out.read_text() == "my own table\n"
    assert predict(images, "--out", out, "--overwrite") == 0
    assert out.read_text().startswith("source,frame_id,")


def test_tcp_predict_replaces_what_it_wrote_itself(images, tmp_path, capsys):
    out, overlay = tmp_path / "p.json", tmp_path / "ov"
    assert predict(images, "--out", out, "--overlay", overlay) == 0
    first = out.read_bytes()
    assert predict(images, "--out", out, "--overlay", overlay) == 0  # its own files: replaced without --overwrite
    assert json.loads(out.read_bytes())["n_frames"] == json.loads(first)["n_frames"] == 2
    listed = json.loads((overlay / MANIFEST).read_text())
    assert sorted(listed["files"]) == ["a.jpg.png", "a.png.png"] and listed["written_by"] == "tcp predict"
    assert "p.json" in json.loads((tmp_path / MANIFEST).read_text())["files"]


def test_the_help_says_how_tcp_knows_what_it_wrote(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--overwrite" in text and MANIFEST in text


def test_a_manifest_tcp_did_not_write_is_refused_not_replaced(images, tmp_path, capsys):
    overlay = tmp_path / "ov"
    overlay.mkdir()
    foreign = overlay / MANIFEST
    foreign.write_text('{"files": ["a.jpg.png"]}')
    (overlay / "a.jpg.png").write_bytes(b"mine")
    assert predict(images, "--overlay", overlay) == 1
    err = one_line(capsys)
    assert str(foreign) in err and "--overwrite" in err, err
    assert foreign.read_text() == '{"files": ["a.jpg.png"]}' and (overlay / "a.jpg.png").read_bytes() == b"mine"
