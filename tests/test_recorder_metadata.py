"""What the recorder's metadata says about its hash, and its cached SigMF schema check.

The SHA-512 runs behind the writer (acquisition.recorder, "Hash thread"); the metadata says
how long after the last byte was written it was finished. The schema is checked once per
process and every recording is validated against it, refusing exactly what sigmf refuses.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jsonschema
import pytest
import sigmf

from acquisition.recorder import CounterPatternSource, Recorder, _validate_sigmf


def test_metadata_says_when_the_hash_was_finished(tmp_path: Path) -> None:
    rec = Recorder(CounterPatternSource(122.88e6), tmp_path, buffer_samples=4096)
    result = rec.record("c", 100_000, frequency_hz=28e9)
    assert result.complete
    g = json.loads((tmp_path / "c.sigmf-meta").read_text())["global"]
    assert g["core:sha512"] == hashlib.sha512((tmp_path / "c.sigmf-data").read_bytes()).hexdigest()
    lag_s = g["mmsense:sha512_after_write_s"]
    assert isinstance(lag_s, float) and 0.0 <= lag_s <= result.elapsed_s


def test_cached_schema_check_refuses_what_sigmf_refuses() -> None:
    good = sigmf.SigMFFile(global_info={sigmf.DATATYPE_KEY: "ci16_le"})
    _validate_sigmf(good)
    good.validate()
    bad = sigmf.SigMFFile(global_info={sigmf.DATATYPE_KEY: 16})
    with pytest.raises(jsonschema.exceptions.ValidationError) as ours:
        _validate_sigmf(bad)
    with pytest.raises(jsonschema.exceptions.ValidationError) as theirs:
        bad.validate()
    assert ours.value.message == theirs.value.message
