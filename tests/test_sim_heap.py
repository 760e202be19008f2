"""uwbml.sim.heap: the allocator settings of the CIR pipeline, and the opt-out."""

from __future__ import annotations

import platform

import pytest

from uwbml.sim import heap

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


def test_opt_out_leaves_the_allocator_alone(monkeypatch):
    monkeypatch.setenv("UWBML_RETAIN_HEAP", "0")
    assert heap._apply() is False


@pytest.mark.skipif(not GLIBC, reason="mallopt settings are glibc-only")
def test_glibc_accepts_the_settings_and_they_apply_once(monkeypatch):
    monkeypatch.delenv("UWBML_RETAIN_HEAP", raising=False)
    assert heap.MMAP_THRESHOLD_BYTES <= heap.TRIM_THRESHOLD_BYTES
    assert heap._apply() is True
    first = heap.retain_freed_heap()
    assert heap.retain_freed_heap() is first  # once per process: the recorded answer


def test_other_c_libraries_are_left_alone(monkeypatch):
    monkeypatch.delenv("UWBML_RETAIN_HEAP", raising=False)
    monkeypatch.setattr(platform, "libc_ver", lambda: ("musl", "1.2"))
    assert heap._apply() is False
