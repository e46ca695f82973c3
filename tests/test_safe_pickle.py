"""The Bridge unpickler against pickles built to escape it with numpy alone.

numpy's ``dtype.__setstate__`` trusts the flags a pickle gives it, so the allow-listed
``numpy.dtype`` + ``_reconstruct`` can build an array whose dtype holds an object field but
claims it holds none; its bytes are then read as ``PyObject*`` by the first cast. Each payload
below is built with numpy's own pickle machinery and really segfaults the process without the
post-load walk (checked against the unfixed code: every variant died with SIGSEGV). The crash
check runs in a child process (tests/fuzz_harness.py), so a segfault fails the test instead of
killing pytest.
"""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from tests.fixtures.formats import bridge as bridge_fixture
from tests.fuzz_harness import Child
from uniskill_data.errors import SourceError
from uniskill_data.safe_pickle import load_data_pickle, unsafe_value

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is not installed (dev extra)")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

POINTER = (0xDEADBEEF).to_bytes(8, "little")  # the "object" the forged array points at


class _Reduce:
    """Pickles as an arbitrary (callable, args[, state]) triple: how a hand-made payload looks."""

    def __init__(self, *reduce):
        self.reduce = reduce

    def __reduce__(self):
        return self.reduce


def _forged_dtype(base: str, subarray, names, fields) -> _Reduce:
    # dtype state v3: (version, byteorder, subarray, names, fields, elsize, alignment, flags);
    # flags 0 = "holds no Python objects", whatever the fields say.
    return _Reduce(np.dtype, (base, False, True), (3, "|", subarray, names, fields, 8, 1, 0))


def _array(dtype, raw: bytes = POINTER) -> _Reduce:
    from numpy._core import multiarray

    return _Reduce(multiarray._reconstruct, (np.ndarray, (0,), b"b"), (1, (1,), dtype, False, raw))


def _payloads() -> dict[str, object]:
    from numpy._core import multiarray, numeric

    struct = _forged_dtype("V8", None, ("a",), {"a": (np.dtype("O"), 0)})
    return {
        # The payload: a structured dtype with an object field, flags say "no objects".
        "structured_object_field": {"time_stamp": _array(struct)},
        "subarray_of_objects": {"state": _array(_forged_dtype("V8", (np.dtype("O"), (1,)), None, None))},
        "object_dtype_flags_cleared": {"state": _array(_Reduce(np.dtype, ("O8", False, True),
                                                               (3, "|", None, None, None, -1, -1, 0)))},
        "void_scalar": {"state": [_Reduce(multiarray.scalar, (struct, POINTER))]},
        "protocol5_frombuffer": {"state": _Reduce(numeric._frombuffer, (POINTER, struct, (1,), "C"))},
        # Hidden deep in policy_out.pkl's list of per-step dicts.
        "nested_in_policy_steps": [{"actions": np.zeros(7)}, {"actions": _array(struct)}],
    }


PAYLOADS = _payloads()


@pytest.fixture(scope="module")
def child():
    c = Child(timeout_s=60)
    yield c
    c.close()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", sorted(PAYLOADS))
@pytest.mark.parametrize("protocol", [2, 5])
def test_forged_dtype_payload_is_refused_not_crashed(name, protocol, tmp_path, child):
    path = tmp_path / "obs_dict.pkl"
    blob = pickle.dumps(PAYLOADS[name], protocol=protocol)
    if protocol == 2:
        blob = blob.replace(b"cnumpy._core.", b"cnumpy.core.")  # as numpy 1.x (Bridge's collection) wrote it
    path.write_bytes(blob)
    result = child.call("consume_pickle", str(path))  # ChildDied here = the segfault
    assert result["outcome"] == "skipped", result
    assert result["path"] == str(path)
    assert "refused" in result["reason"] or "unreadable pickle" in result["reason"], result


@pytest.mark.timeout(120)
def test_payload_in_a_real_bridge_trajectory_skips_the_episode(tmp_path, child):
    info = bridge_fixture.write_fixture(tmp_path / "bridge", frames=4, cameras=1)
    obs = os.path.join(info["traj_dirs"][0], "obs_dict.pkl")
    with open(obs, "wb") as f:
        f.write(pickle.dumps(PAYLOADS["structured_object_field"], protocol=2))
    result = child.call("parse_source", info["options"])
    assert result["outcome"] == "ok", result
    outcomes = [e["outcome"] for e in result["episodes"]]
    assert outcomes[0] == "skipped" and set(outcomes[1:]) == {"ok"}, result
    bad = result["episodes"][0]
    assert bad["path"] == obs and "structured dtype" in bad["reason"] and bad["episode"].endswith("traj0/images0")


def test_plain_data_still_loads_and_object_arrays_are_refused(tmp_path):
    good = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.array(["x", "yz"]), "t": np.datetime64(1, "s"),
            "c": [np.int64(3), np.bool_(True), 1.5, None, b"x"], "d": {frozenset({1}): (np.complex64(1j),)}}
    path = tmp_path / "good.pkl"
    path.write_bytes(bridge_fixture.numpy1_pickle(good))
    back = load_data_pickle(path)
    np.testing.assert_array_equal(back["a"], good["a"])
    assert back["c"] == good["c"]
    # A genuine object array is refused too: its elements cannot be checked without reading them.
    path.write_bytes(pickle.dumps({"e": np.array(["s", 1], dtype=object)}))
    with pytest.raises(SourceError, match=r"dtype kind 'O'") as exc:
        load_data_pickle(path, episode="ep")
    assert exc.value.path == str(path) and exc.value.episode == "ep"


def test_walk_refuses_subclasses_and_survives_cycles_and_depth():
    assert "ndarray subclass" in unsafe_value({"m": np.ma.masked_array([1.0])})
    assert "ndarray subclass" in unsafe_value([np.matrix([[1.0]])])
    assert "structured dtype" in unsafe_value(np.zeros(2, dtype=[("a", "f8")]))
    assert "object of type" in unsafe_value([object()])
    loop: list = [1]
    loop.append(loop)
    assert unsafe_value(loop) is None
    deep: list = []
    for _ in range(100_000):  # deeper than the recursion limit: the walk is iterative
        deep = [deep]
    assert unsafe_value(deep) is None


# ---- fuzz: mutated real Bridge pickles --------------------------------------------------------

FUZZ_EXAMPLES = int(os.environ.get("UNISKILL_FUZZ_EXAMPLES", "60"))


@pytest.fixture(scope="module")
def bridge_pickles(tmp_path_factory):
    info = bridge_fixture.write_fixture(tmp_path_factory.mktemp("bridge"), frames=4, cameras=1)
    traj = info["traj_dirs"][0]
    blobs = {name: open(os.path.join(traj, name), "rb").read() for name in ("obs_dict.pkl", "policy_out.pkl")}
    # The payload spliced into real pickles is the mutation most likely to matter.
    blobs["forged.pkl"] = bridge_fixture.numpy1_pickle(PAYLOADS["structured_object_field"])
    return blobs


_mutation = st.one_of(
    st.tuples(st.just("flip"), st.floats(0, 1, exclude_max=True), st.integers(1, 255)),
    st.tuples(st.just("truncate"), st.floats(0, 1, exclude_max=True), st.just(0)),
    st.tuples(st.just("insert"), st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
    st.tuples(st.just("splice"), st.floats(0, 1, exclude_max=True), st.integers(1, 64)),
)


def _mutate(blob: bytes, donor: bytes, mutations) -> bytes:
    data = bytearray(blob)
    for op, where, value in mutations:
        i = int(where * len(data)) if data else 0
        if op == "flip" and data:
            data[i] ^= value
        elif op == "truncate":
            del data[i:]
        elif op == "insert":
            data[i:i] = bytes([value])
        elif op == "splice":  # a run of another real pickle's bytes (its opcodes, its globals)
            j = int(where * max(1, len(donor) - value))
            data[i:i + value] = donor[j:j + value]
    return bytes(data)


@pytest.mark.timeout(300)
def test_fuzz_mutated_bridge_pickles(bridge_pickles, tmp_path, child):
    names = sorted(bridge_pickles)
    seen = {"ok": 0, "skipped": 0}

    @settings(max_examples=FUZZ_EXAMPLES, derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(names), st.sampled_from(names), st.lists(_mutation, min_size=1, max_size=4))
    def run(name, donor, mutations):
        path = tmp_path / name
        path.write_bytes(_mutate(bridge_pickles[name], bridge_pickles[donor], mutations))
        result = child.call("consume_pickle", str(path))
        assert result["outcome"] in ("ok", "skipped"), result.get("traceback", result)
        if result["outcome"] == "skipped":
            assert result["path"] == str(path), result
        seen[result["outcome"]] += 1

    run()
    assert seen["skipped"] > 0, seen  # the mutations do reach the refusal paths
