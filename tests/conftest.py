"""Shared fixtures: one temporary cache for the whole session, so tests never touch the user's cache."""

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def session_cache(tmp_path_factory):
    d = tmp_path_factory.mktemp("tcp-cache")
    old = os.environ.get("TCP_CACHE_DIR")
    os.environ["TCP_CACHE_DIR"] = str(d)
    yield d
    if old is None:
        os.environ.pop("TCP_CACHE_DIR", None)
    else:
        os.environ["TCP_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def tcp_exe():
    exe = Path(sys.executable).with_name("tcp")
    assert exe.exists(), f"the tcp console script is not installed beside {sys.executable}"
    return str(exe)
