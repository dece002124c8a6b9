"""Cache keys that change when results would, and only then (issue 12 defect 8)."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.conftest import REPO


def _flip_byte(path: Path, offset: int = -5, keep_mtime: bool = False) -> None:
    """Change one byte of ``path`` in place (same size); optionally put the old mtime back."""
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))
    if keep_mtime:
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert path.stat().st_size == st.st_size


def _run_folder(root: Path) -> Path:
    """A run-log folder as the fingerprint sees it: run.yaml, the tables, images and truth."""
    (root / "images").mkdir(parents=True)
    (root / "truth").mkdir()
    (root / "run.yaml").write_text("name: r0\n")
    (root / "frames.csv").write_text("frame_id,t,file\n0,0.0,images/000000.jpg\n1,0.1,images/000001.jpg\n")
    (root / "imu.csv").write_text("t,az\n0.0,1.0\n0.1,1.0\n")
    for i in range(2):
        (root / "images" / f"{i:06d}.jpg").write_bytes(bytes(range(256)) * 8)
    (root / "truth" / "frames.csv").write_text("frame_id,t,z_true\n0,0.0,0.0\n")
    return root


def _bag_folder(root: Path) -> Path:
    root.mkdir(parents=True)
    (root / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (root / "bag_0.db3").write_bytes(bytes(range(256)) * 16)
    return root


@pytest.mark.parametrize("changed", ["images/000001.jpg", "truth/frames.csv"])
def test_rerecorded_run_of_the_same_sizes_gets_a_new_fingerprint(tmp_path, changed):
    from tcp.data.sources import fingerprint_runs

    run = _run_folder(tmp_path / "run_000")
    before = fingerprint_runs([run])
    _flip_byte(run / changed)
    assert fingerprint_runs([run]) != before


def test_rerecorded_bag_of_the_same_size_gets_a_new_fingerprint(tmp_path):
    from tcp.data.sources import fingerprint_runs

    bag = _bag_folder(tmp_path / "bag")
    before = fingerprint_runs([bag])
    _flip_byte(bag / "bag_0.db3", offset=100)
    assert fingerprint_runs([bag]) != before


def test_bag_frame_cache_key_follows_content_with_the_mtime_put_back(tmp_path):
    from tcp.data.rosbag.frames import _cache_key

    bag = _bag_folder(tmp_path / "bag")
    side = tmp_path / "none.yaml"
    before = _cache_key(bag, side, "/camera/image")
    _flip_byte(bag / "bag_0.db3", offset=100, keep_mtime=True)
    assert _cache_key(bag, side, "/camera/image") != before


KEYS_SCRIPT = textwrap.dedent(r"""
    import json, sys
    from pathlib import Path
    import numpy as np
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf
    import tcp
    from tcp.core import plugins
    from tcp.cli import conf_dir
    from tcp.data.featurecache import _per_run_key, stage_key
    from tcp.sim.source import sim_cache_key
    from tcp.experiment import build_stages, container
    from tcp.reporting.figures import figure_code
    from tcp.model.gated import FitCache
    from tcp.sim import sim_small_config

    pkg = Path(tcp.__file__).parent
    assert str(pkg).startswith(sys.argv[1]), pkg  # the copy is the tcp imported
    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stages = build_stages(cfg)
    stage_cfgs = {k: container(cfg[k]) for k in ("tnud", "roi", "descriptor", "motion")}
    X, y = np.arange(6.0).reshape(3, 2), np.arange(3.0)

    def keys():
        return {"sim": sim_cache_key(sim_small_config()),
                "features": stage_key(_per_run_key(stages, stage_cfgs, container(cfg.pairing))),
                "fit": FitCache(Path(sys.argv[1]) / "fits", container(cfg.regressor)).key(X, y),
                "figures": figure_code(stages["roi"])}

    def edit(rel, text):
        with open(pkg / rel, "a") as f:
            f.write(text)

    out = {"start": keys()}
    edit("reporting/compare.py", "\n_CACHEKEY_TEST = 1\n")
    out["compare"] = keys()
    edit("stages/regressor.py", "\n# a comment changes no result\n")
    out["comment"] = keys()
    edit("stages/regressor.py", "\n_CACHEKEY_TEST = 1\n")
    out["regressor"] = keys()
    edit("stages/roi.py", "\n_CACHEKEY_TEST = 1\n")
    out["roi"] = keys()
    edit("sim/render.py", "\n_CACHEKEY_TEST = 1\n")
    out["render"] = keys()
    edit("reporting/figures.py", "\n_CACHEKEY_TEST = 1\n")
    out["figures"] = keys()
    edit("gp/linalg.py", "\n_CACHEKEY_TEST = 1\n")
    out["gp"] = keys()
    print(json.dumps(out))
""")


@pytest.fixture(scope="module")
def keys_after_edits(tmp_path_factory):
    """Cache keys computed by a copy of tcp's source, after each of a series of edits to the copy."""
    d = tmp_path_factory.mktemp("tcp-copy")
    shutil.copytree(REPO / "src" / "tcp", d / "src" / "tcp", ignore=shutil.ignore_patterns("__pycache__"))
    (d / "keys.py").write_text(KEYS_SCRIPT)
    env = {
        **os.environ,
        "PYTHONPATH": str(d / "src"),
        "TCP_CONF_DIR": str(REPO / "conf"),
        "TCP_CACHE_DIR": str(d / "cache"),
        "PYTHONDONTWRITEBYTECODE": "1",
    }
    r = subprocess.run(
        [sys.executable, str(d / "keys.py"), str(d)], env=env, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # a Python process on an edited copy of tcp
def test_editing_compare_or_a_comment_leaves_every_cache_valid(keys_after_edits):
    k = keys_after_edits
    assert k["compare"] == k["start"]
    assert k["comment"] == k["start"]


@pytest.mark.slow  # a Python process on an edited copy of tcp
def test_a_code_change_that_alters_results_changes_its_caches_keys_only(keys_after_edits):
    k = keys_after_edits
    assert k["regressor"]["fit"] != k["comment"]["fit"]
    assert k["regressor"]["features"] == k["comment"]["features"] and k["regressor"]["sim"] == k["comment"]["sim"]
    assert k["roi"]["features"] != k["regressor"]["features"]
    assert k["roi"]["fit"] == k["regressor"]["fit"] and k["roi"]["sim"] == k["regressor"]["sim"]
    assert k["render"]["sim"] != k["roi"]["sim"]
    assert k["render"]["fit"] == k["roi"]["fit"]
    assert k["regressor"]["figures"] == k["comment"]["figures"] and k["roi"]["figures"] != k["regressor"]["figures"]
    assert k["figures"]["figures"] != k["render"]["figures"]
    assert {n: v for n, v in k["figures"].items() if n != "figures"} == {
        n: v for n, v in k["render"].items() if n != "figures"
    }
    assert k["gp"]["fit"] != k["figures"]["fit"]  # the GP implementation (tcp.gp) is part of the fit's key ...
    assert {n: v for n, v in k["gp"].items() if n != "fit"} == {n: v for n, v in k["figures"].items() if n != "fit"}


# ---- the module sets --------------------------------------------------------------------------------


def _top_level_tcp_imports(path: Path) -> set:
    """The tcp modules a source file imports at module level (``from tcp.x import y`` -> ``tcp.x`` or, for
    ``from tcp.stages import StageSpec``, the package's own ``tcp.stages.__init__``)."""
    import ast
    import importlib.util

    out = set()
    for node in ast.parse(path.read_text()).body:
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for n in names:
            if n == "tcp" or n.startswith("tcp."):
                spec = importlib.util.find_spec(n)
                out.add(n + ".__init__" if spec.submodule_search_locations and n != "tcp" else n)
    return out


def BUILT_IN_STAGES():
    """The default stages' classes (what feature_modules reads of a built stage is its class)."""
    from tcp.stages.descriptor import Sfta
    from tcp.stages.motion import AmplitudeDistance
    from tcp.stages.roi import WheelTrackRoi
    from tcp.stages.tnud import ContrastDistanceTnud

    return {"roi": WheelTrackRoi, "tnud": ContrastDistanceTnud, "descriptor": Sfta, "motion": AmplitudeDistance}


# tcp: __version__ only; tcp.core.errors: messages only; tcp.core.cachekey: the cache root and the keys themselves;
# tcp.data.sources: read_run's dispatch (the reading itself is tcp.data.runlog's and tcp.data.rosbag's);
# tcp.core.parallel: how many worker processes and which start method (outputs do not depend on them:
# tests/test_parallel.py checks 1 vs 2 workers); tcp.core.buildonce: how an entry is built once and verified
# (lock, private name, rename, manifest), never what it holds; tcp.core.limits: which sizes are refused, never a result
NOT_RESULTS = {
    "tcp",
    "tcp.core.errors",
    "tcp.core.cachekey",
    "tcp.data.sources",
    "tcp.core.parallel",
    "tcp.core.buildonce",
    "tcp.core.limits",
}


@pytest.mark.parametrize(
    "name", ["SIM_MODULES", "FEATURE_MODULES", "FIT_MODULES", "BAG_FRAME_MODULES", "FIGURE_MODULES"]
)
def test_each_module_set_holds_what_its_modules_import(name):
    from tcp.core import cachekey

    modules = {m for m in getattr(cachekey, name) if ":" not in m}
    for m in modules:
        (path,) = cachekey.module_files(m)
        missing = _top_level_tcp_imports(path) - modules - NOT_RESULTS
        assert not missing, f"{name}: {m} imports {sorted(missing)}"


def test_readme_compare_and_figures_are_in_no_cache_key():
    from tcp.core import cachekey

    stages = BUILT_IN_STAGES()
    sets = [
        cachekey.SIM_MODULES,
        cachekey.feature_modules(stages),
        cachekey.fit_modules({}),
        cachekey.BAG_FRAME_MODULES,
    ]
    files = {f.resolve() for s in sets for m in s for f in cachekey.module_files(m.partition(":")[0])}
    src = REPO / "src" / "tcp"
    for never in (
        REPO / "README.md",
        *(src / "reporting" / "compare").glob("*.py"),
        src / "reporting" / "figures.py",
        src / "reporting" / "report.py",
        *(src / "reporting" / "tracking").glob("*.py"),
        src / "cli" / "__init__.py",
        src / "experiment.py",
        src / "online" / "serving.py",
        src / "online" / "predict.py",
        src / "compat.py",
    ):
        assert never.resolve() not in files
    assert (src / "stages" / "regressor.py").resolve() in files and (src / "sim" / "render.py").resolve() in files


def test_a_plugin_stage_brings_its_whole_package(tmp_path, monkeypatch):
    from tcp.core import cachekey

    pkg = tmp_path / "myplug"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "stage.py").write_text("from myplug.helper import f\nclass Descriptor:\n    pass\n")
    (pkg / "helper.py").write_text("def f(x):\n    return x + 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from myplug.stage import Descriptor

    from tcp.stages.roi import WheelTrackRoi

    stages = {**BUILT_IN_STAGES(), "descriptor": Descriptor}
    mods = cachekey.feature_modules(stages)
    assert "myplug" in mods
    assert cachekey.stage_module(WheelTrackRoi) == "tcp.stages.roi"
    assert cachekey.target_module("myplug.kernels.Linear") == "myplug"
    assert cachekey.fit_modules(
        {"_target_": "tcp.gp.exact.ExactGPRegressor", "kernel": {"_target_": "myplug.kernels.Linear"}}
    ) == tuple(sorted(set(cachekey.FIT_MODULES) | {"myplug", "tcp.gp.exact"}))
    before = cachekey.source_hash(mods)
    (pkg / "helper.py").write_text("def f(x):\n    return x + 2\n")  # a helper the stage imports
    assert cachekey.source_hash(mods) != before


def _fake_stage(tmp_path, monkeypatch, package, body):
    """A stage class of a plugin package ``package`` written under ``tmp_path`` (its module is never
    imported: the keys read the class's module name and the package's source files)."""
    pkg = tmp_path / package
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "stage.py").write_text(body)
    monkeypatch.syspath_prepend(str(tmp_path))
    return type("Descriptor", (), {"__module__": f"{package}.stage"})


def test_a_stage_importing_a_library_has_its_version_in_the_feature_key(tmp_path, monkeypatch):
    import importlib.metadata as md

    from tcp.data.featurecache import feature_code

    desc = _fake_stage(
        tmp_path,
        monkeypatch,
        "myplug_torch",
        "import numpy as np\nimport torch\n\nclass Net(torch.nn.Module):\n    pass\n",
    )
    stages = {**BUILT_IN_STAGES(), "descriptor": desc}
    before, sfta_before = feature_code(stages), feature_code(BUILT_IN_STAGES())
    real = md.version
    monkeypatch.setattr(md, "version", lambda d: "999.0" if d == "torch" else real(d))
    after, sfta_after = feature_code(stages), feature_code(BUILT_IN_STAGES())
    assert "torch==999.0" in after["libraries"].get("torch", ""), after["libraries"]
    assert after != before, "another torch version must give another feature key"
    assert after["source"] == before["source"]
    assert sfta_after == sfta_before and "torch" not in sfta_after["libraries"]  # the built-in SFTA


def test_source_hash_ignores_comments_and_docstrings_and_names_one_definition(tmp_path, monkeypatch):
    from tcp.core import cachekey

    (tmp_path / "mymod.py").write_text(
        '"""Doc."""\nA = 1\n\ndef f(x):\n    """Doc."""\n    return x + A\n\ndef g():\n    return 0\n'
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    whole, f_only = cachekey.source_hash(["mymod"]), cachekey.source_hash(["mymod:f"])
    (tmp_path / "mymod.py").write_text(
        '"""Other doc."""\n# a comment\nA = 1\n\n\ndef f(x):  # same\n    return x + A\n\ndef g():\n    return 0\n'
    )
    assert cachekey.source_hash(["mymod"]) == whole and cachekey.source_hash(["mymod:f"]) == f_only
    (tmp_path / "mymod.py").write_text("A = 1\n\ndef f(x):\n    return x + A\n\ndef g():\n    return 1\n")
    assert cachekey.source_hash(["mymod"]) != whole
    assert cachekey.source_hash(["mymod:f"]) == f_only  # g changed, f did not
    with pytest.raises(ValueError, match="no top-level 'h'"):
        cachekey.source_hash(["mymod:h"])
    with pytest.raises(ValueError, match="not installed"):
        cachekey.source_hash(["no_such_module_xyz"])


def test_a_module_is_parsed_once_across_processes_until_it_changes(tmp_path, monkeypatch):
    """The code digest and imports of a source file are remembered on disk by its stamp: a new process
    (an empty in-process memo) reads them back without parsing; an edit parses it again."""
    from tcp.core import cachekey

    monkeypatch.setenv("TCP_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.syspath_prepend(str(tmp_path))
    src = tmp_path / "memomod.py"
    src.write_text("import numpy\n\ndef f(x):\n    return x + 1\n")
    parsed = []
    real_digest, real_imports = cachekey._code_digest, cachekey._import_names
    monkeypatch.setattr(
        cachekey, "_code_digest", lambda path, name=None: parsed.append(path.name) or real_digest(path, name)
    )
    monkeypatch.setattr(cachekey, "_import_names", lambda path: parsed.append(path.name) or real_imports(path))

    def new_process():
        monkeypatch.setattr(cachekey, "_CODE_DIGESTS", {})
        monkeypatch.setattr(cachekey, "_IMPORTS", {})
        return cachekey.source_hash(["memomod"]), cachekey.imported_libraries(["memomod"])

    first = new_process()
    assert first[1] == ("numpy",) and parsed == ["memomod.py", "memomod.py"]
    assert new_process() == first and len(parsed) == 2  # read back from the index: not parsed again
    src.write_text("import scipy\n\ndef f(x):\n    return x + 20\n")  # a new size: a new stamp whatever the clock
    edited = new_process()
    assert edited[0] != first[0] and edited[1] == ("scipy",) and len(parsed) == 4


def test_the_installed_distributions_are_remembered_until_one_is_installed(tmp_path, monkeypatch):
    """The import-name -> distribution map is importlib.metadata's, read back from disk by a new process
    (an empty in-process memo) without scanning the distributions, and computed again once a distribution
    appears on sys.path (here a new dist-info folder)."""
    import importlib.metadata as md

    from tcp.core import cachekey

    monkeypatch.setenv("TCP_CACHE_DIR", str(tmp_path / "cache"))
    scans = []
    real = md.packages_distributions
    monkeypatch.setattr(md, "packages_distributions", lambda: scans.append(1) or real())

    def new_process():
        monkeypatch.setattr(cachekey, "_DISTRIBUTIONS", None)
        return cachekey.installed_distributions()

    first = new_process()
    assert first == real() and len(scans) == 1
    assert new_process() == first and len(scans) == 1  # read back: no scan
    site = tmp_path / "site"
    info = site / "memo_dist-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: memo-dist\nVersion: 1.0\n")
    (info / "RECORD").write_text("memopkg/__init__.py,,\n")
    monkeypatch.syspath_prepend(str(site))
    again = new_process()
    # scanned again, and importlib's answer now (a process that imported MLflow, whose importlib_metadata
    # finder caches what it found, may not list the new folder before it restarts: its answer all the same)
    assert len(scans) == 2 and again == real()
    memos = sorted((tmp_path / "cache" / cachekey.INDEX_FOLDER).glob("distributions-*.json"))
    assert len(memos) == 2  # one per set of installed distributions
    for damage in ("{not json", '{"version": 1, "fingerprint": "x", "distributions": {}}'):
        for m in memos:
            m.write_text(damage)  # a damaged or foreign memo costs a scan, not a wrong answer
        assert new_process() == again
    assert len(scans) == 4


# ---- content digests ---------------------------------------------------------------------------------


@pytest.fixture
def counted(monkeypatch):
    """Count the files actually read and hashed; start with an empty in-process memo."""
    from tcp.core import cachekey

    calls = []
    real = cachekey.sha256_file
    monkeypatch.setattr(cachekey, "sha256_file", lambda p: calls.append(Path(p).name) or real(p))
    monkeypatch.setattr(cachekey, "_MEMO", {})
    return calls


def test_each_file_is_hashed_once_across_processes(tmp_path, counted, monkeypatch):
    import hashlib

    from tcp.core import cachekey

    run = _run_folder(tmp_path / "run_000")
    index = tmp_path / "index"
    files = cachekey.tree_files(run)
    assert [f.relative_to(run).as_posix() for f in files] == [
        "frames.csv",
        "images/000000.jpg",
        "images/000001.jpg",
        "imu.csv",
        "run.yaml",
        "truth/frames.csv",
    ]
    d = cachekey.file_digests(files, index)
    assert d[run / "run.yaml"] == hashlib.sha256(b"name: r0\n").hexdigest()
    assert len(counted) == 6
    cachekey.file_digests(files, index)
    assert len(counted) == 6  # this process remembers
    monkeypatch.setattr(cachekey, "_MEMO", {})  # a new process: the on-disk index remembers
    assert cachekey.file_digests(files, index) == d
    assert len(counted) == 6
    assert len(list((index / cachekey.INDEX_FOLDER).glob("*.json"))) == 3  # one per folder
    (run / "imu.csv").write_text("t,az\n0.0,1.0\n0.1,1.0\n")  # rewritten, same content: hashed again, same digest
    assert cachekey.file_digests(files, index) == d
    assert counted[6:] == ["imu.csv"]


def test_a_changed_inode_or_mtime_or_restored_mtime_is_seen(tmp_path, counted):
    from tcp.core import cachekey

    index = tmp_path / "index"
    f = tmp_path / "a.bin"
    f.write_bytes(b"x" * 1000)
    first = cachekey.file_digest(f, index)
    g = tmp_path / "b.bin"
    g.write_bytes(b"y" * 1000)
    os.replace(g, f)  # a new inode (a re-recorded file moved in)
    assert cachekey.file_digest(f, index) != first
    second = cachekey.file_digest(f, index)
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # touched: hashed again, same digest
    n = len(counted)
    assert cachekey.file_digest(f, index) == second and len(counted) == n + 1
    _flip_byte(f, keep_mtime=True)  # edited in place, size and mtime put back: the ctime moved
    assert cachekey.file_digest(f, index) != second


def test_a_damaged_index_costs_a_rehash_not_a_wrong_digest(tmp_path, counted, monkeypatch):
    from tcp.core import cachekey

    index = tmp_path / "index"
    f = tmp_path / "a.bin"
    f.write_bytes(b"data")
    good = cachekey.file_digest(f, index)
    (ipath,) = (index / cachekey.INDEX_FOLDER).glob("*.json")
    for text in (
        "{not json",
        "[]",
        json.dumps({"version": 1, "folder": str(tmp_path.resolve()), "files": {"a.bin": [1, 2, 3, 4, "bad"]}}),
    ):
        ipath.write_text(text)
        monkeypatch.setattr(cachekey, "_MEMO", {})
        assert cachekey.file_digest(f, index) == good
    assert len(counted) == 4  # the first digest and one per damaged index


def test_an_unreadable_file_is_an_input_error_naming_it(tmp_path):
    from tcp.core import cachekey
    from tcp.core.errors import InputError

    with pytest.raises(InputError, match="missing.jpg"):
        cachekey.file_digest(tmp_path / "missing.jpg", tmp_path / "index")


def test_fingerprint_ignores_hidden_files_and_follows_renames_inside(tmp_path):
    from tcp.data.sources import fingerprint_runs

    run = _run_folder(tmp_path / "run_000")
    fp = fingerprint_runs([run])
    (run / ".DS_Store").write_bytes(b"junk")
    assert fingerprint_runs([run]) == fp
    moved = tmp_path / "elsewhere" / "run_000"
    moved.parent.mkdir()
    run.rename(moved)
    assert fingerprint_runs([moved]) == fp  # the content, not the location
    (moved / "images" / "000001.jpg").rename(moved / "images" / "000002.jpg")
    assert fingerprint_runs([moved]) != fp
