"""rodexp.data: the one JSON converter, cache keys, atomic publishing and the cache lock."""

import hashlib
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from rodexp import data


def test_json_default_makes_numpy_paths_and_configs_plain():
    obj = {"a": np.arange(6.0).reshape(2, 3), "i": np.int64(3), "f": np.float32(0.5),
           "b": np.bool_(True), "p": Path("/x/y"), "cfg": OmegaConf.create({"k": [1, 2]}),
           "t": (np.float64(1.5), 2)}
    text = json.dumps(obj, default=data.json_default, sort_keys=True)
    back = json.loads(text)
    assert back == {"a": [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]], "i": 3, "f": 0.5, "b": True,
                    "p": "/x/y", "cfg": {"k": [1, 2]}, "t": [1.5, 2]}
    assert type(back["i"]) is int
    # to_jsonable gives the same without a default (and nothing left for json to refuse)
    assert json.loads(json.dumps(data.to_jsonable(obj), sort_keys=True)) == back


def test_config_key_is_the_sha256_of_the_sorted_json():
    payload = {"b": [1, 2.5], "a": {"y": "s", "x": None}}
    expected = hashlib.sha256(b'{"a": {"x": null, "y": "s"}, "b": [1, 2.5]}').hexdigest()[:16]
    assert data.config_key(payload) == expected
    assert data.config_key(dict(reversed(list(payload.items())))) == expected


def test_publish_is_atomic_and_keeps_the_first_entry(tmp_path):
    dest = tmp_path / "cache" / "abc"
    first, second = data.staging_dir(dest), data.staging_dir(dest)
    assert first.parent == dest.parent and first.name.startswith(".abc-") and first != second
    (first / "f").write_text("first")
    (second / "f").write_text("second")
    data.publish(first, dest)
    data.publish(second, dest)  # a parallel job got there first: ours is dropped
    assert (dest / "f").read_text() == "first"
    assert sorted(p.name for p in dest.parent.iterdir()) == ["abc"]


def test_cache_lock_excludes_a_second_holder(tmp_path):
    from filelock import Timeout

    path = tmp_path / ".key.lock"
    order = []

    def other():
        with data.cache_lock(path):
            order.append("other")

    with data.cache_lock(path):
        t = threading.Thread(target=other)
        t.start()
        time.sleep(0.2)
        order.append("first")  # the other holder is still waiting
        with pytest.raises(Timeout):
            data.cache_lock(path).acquire(timeout=0.05)
    t.join(5)
    assert order == ["first", "other"]


def test_dataset_round_trip_with_numpy_metadata(tmp_path):
    C = np.random.default_rng(0).normal(size=(4, 5, 2))
    R = np.arange(8.0).reshape(4, 2)
    npz, js = data.save_dataset(tmp_path / "d", C, R, meta={"seed": np.int64(3),
                                                             "dof": np.array([True, False])})
    C2, R2, meta = data.load_dataset(npz)
    np.testing.assert_array_equal(C2, C)
    np.testing.assert_array_equal(R2, R)
    assert meta["seed"] == 3 and meta["dof"] == [True, False]
    assert meta["sha256"] == data.arrays_sha256({"C": C, "R": R})


def test_old_dataset_address_is_the_core_module():
    from rodexp.plugins.backends.sim import dataset

    assert dataset.load_dataset is data.load_dataset
    assert dataset.DatasetError is data.DatasetError
