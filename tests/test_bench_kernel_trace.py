"""bench.kernel_trace's accounting: HLO instructions to stages and module scopes, a device
plane's kernels taken once from its stream lines, the union of kernel intervals, the stages'
stretches on the timeline, on hand-built HLO and traces."""

import jax.numpy as jnp
import pytest
from jax.profiler import ProfileData

from bench.kernel_trace import (
    Kernel,
    busy_ns,
    device_kernels,
    parse_hlo,
    scope_of,
    stage_spans_ns,
    state_digest,
    summarise,
)

LOOP = "jit(run)/vmap()/while/body/closed_call"


def instruction(name: str, text: str, op_name: str) -> str:
    return f'  {name} = {text}, metadata={{op_name="{LOOP}/{op_name}" stack_frame_id=4}}'


HLO = "\n".join([
    "ENTRY %main {",
    instruction("%custom-call.7", 'f32[7,6144,256]{2,1,0} custom-call(%a, %b), '
                'custom_call_target="__cublas$gemm"',
                "update/while/body/transpose(jvp(ValueCritic))/torso/Dense_1/dot_general"),
    instruction("%loop_gather_fusion.2", "f32[7,3072,2,55]{3,2,1,0} fusion(%c), kind=kLoop",
                "update/while/body/jit(_shuffle)/gather"),
    instruction("ROOT %input_reduce_fusion", "f32[7]{0} fusion(%d), kind=kInput",
                "rollout/while/body/mjx/reduce_sum"),
    "  %wrapped_copy.1 = f32[7,2]{1,0} copy(%e)",
    "}",
])


def test_each_instruction_gets_its_kind_stage_and_scope():
    hlo = parse_hlo(HLO)
    gemm, gather = hlo["custom-call.7"], hlo["loop_gather_fusion.2"]
    assert (gemm.kind, gemm.stage, gemm.scope) == (
        "gemm", "update", "transpose(jvp(ValueCritic))/torso/Dense_1"
    )
    assert (gather.kind, gather.stage, gather.scope) == (
        "gather/scatter", "update", "jit(_shuffle)"
    )
    reduce, copy = hlo["input_reduce_fusion"], hlo["wrapped_copy.1"]
    assert (reduce.kind, reduce.stage) == ("reduce", "rollout")
    assert (copy.kind, copy.stage) == ("copy", "other")
    assert scope_of("jit(run)/while/body/add") == "(top level)"


def test_busy_time_is_the_union_of_the_intervals():
    kernels = [Kernel("a", 0, 10), Kernel("b", 5, 10), Kernel("c", 30, 5), Kernel("d", 31, 2)]
    assert busy_ns(kernels) == 15 + 5
    assert busy_ns([]) == 0


def test_a_stage_spans_its_stretches_with_their_gaps():
    kernels = [Kernel("r", 0, 10), Kernel("r", 20, 10), Kernel("u", 40, 5), Kernel("u", 60, 5),
               Kernel("r", 100, 1)]
    stage = {"r": "rollout", "u": "update"}
    assert stage_spans_ns(kernels, lambda k: stage[k.hlo_op]) == {"rollout": 30 + 1, "update": 25}


def test_a_summary_is_per_iteration_and_attributes_the_update():
    hlo = parse_hlo(HLO)
    kernels = [  # two iterations: a rollout reduce, then the gather and two gemm calls
        Kernel("input_reduce_fusion", 0, 1e6), Kernel("loop_gather_fusion.2", 2e6, 1e6),
        Kernel("custom-call.7", 3e6, 2e6), Kernel("custom-call.7", 5e6, 2e6),
        Kernel("input_reduce_fusion", 10e6, 1e6), Kernel("loop_gather_fusion.2", 12e6, 1e6),
        Kernel("custom-call.7", 13e6, 2e6), Kernel("custom-call.7", 15e6, 2e6),
    ]
    row = summarise(kernels, hlo, iterations=2, wall_s=0.02)
    assert row["wall_ms"] == pytest.approx(10.0)
    assert row["busy_ms"] == pytest.approx(6.0)
    assert row["busy_share"] == pytest.approx(0.6)
    assert row["kernels"] == 4
    assert row["stages"]["update"] == pytest.approx({"kernels": 3, "busy_ms": 5.0, "span_ms": 5.0})
    assert row["stages"]["rollout"]["busy_ms"] == pytest.approx(1.0)
    assert row["update_kinds_ms"] == pytest.approx({"gemm": 4.0, "gather/scatter": 1.0})
    top = row["update_top_ops"][0]
    assert (top["hlo_op"], top["ms"], top["calls"]) == ("custom-call.7", pytest.approx(4.0), 2)
    (rollout_op,) = row["rollout_top_ops"]
    assert (rollout_op["hlo_op"], rollout_op["ms"]) == ("input_reduce_fusion", pytest.approx(1.0))
    assert rollout_op["calls"] == 1
    assert sum(row["rollout_kinds_ms"].values()) == pytest.approx(1.0)
    assert row["unmatched_top"] == []


def test_kernels_that_join_no_instruction_are_named_by_their_time():
    hlo = parse_hlo(HLO)
    kernels = [Kernel("custom-call.7", 0, 1e6), Kernel("command_buffer", 2e6, 3e6),
               Kernel("MemcpyD2D", 6e6, 1e6), Kernel("command_buffer", 8e6, 3e6)]
    row = summarise(kernels, hlo, iterations=2, wall_s=0.02)
    assert row["matched_share"] == pytest.approx(0.25)
    assert row["unmatched_top"] == [
        {"name": "command_buffer", "ms": pytest.approx(3.0), "calls": 1},
        {"name": "MemcpyD2D", "ms": pytest.approx(0.5), "calls": 0.5},
    ]


def test_a_state_digest_changes_with_any_bit_of_any_leaf():
    state = {"params": jnp.arange(6.0).reshape(2, 3), "step": jnp.int32(4)}
    same = {"params": jnp.arange(6.0).reshape(2, 3), "step": jnp.int32(4)}
    assert state_digest(state) == state_digest(same)
    nudged = {**state, "params": state["params"].at[1, 2].set(jnp.nextafter(5.0, 6.0))}
    assert state_digest(nudged) != state_digest(state)
    assert state_digest({**state, "step": jnp.int32(5)}) != state_digest(state)


GPU_TRACE = """
planes {
  id: 1 name: "/device:GPU:0"
  lines { id: 1 name: "Stream #7(compute)" timestamp_ns: 100
    events { metadata_id: 1 offset_ps: 1000000 duration_ps: 5000000
             stats { metadata_id: 1 str_value: "custom-call.7" } }
    events { metadata_id: 2 offset_ps: 9000000 duration_ps: 1000000 }
  }
  lines { id: 2 name: "XLA Ops" timestamp_ns: 100
    events { metadata_id: 1 offset_ps: 1000000 duration_ps: 5000000 } }
  event_metadata { key: 1 value { id: 1 name: "sm90_xmma_gemm_kernel" } }
  event_metadata { key: 2 value { id: 2 name: "MemcpyD2D" } }
  stat_metadata { key: 1 value { id: 1 name: "hlo_op" } }
}
planes { id: 2 name: "/host:CPU"
  lines { id: 1 name: "python" events { metadata_id: 1 offset_ps: 0 duration_ps: 9 } }
  event_metadata { key: 1 value { id: 1 name: "PjitFunction(run)" } }
}
"""


def test_a_device_planes_kernels_come_once_from_its_streams(tmp_path):
    path = tmp_path / "trace.xplane.pb"
    path.write_bytes(ProfileData.text_proto_to_serialized_xspace(GPU_TRACE))
    kernels, lines = device_kernels(path)
    # The derived "XLA Ops" line repeats the gemm and the host plane is left out; an
    # activity without an hlo_op (a copy) keeps its own name.
    assert kernels == [Kernel("custom-call.7", 1100.0, 5000.0), Kernel("MemcpyD2D", 9100.0, 1000.0)]
    assert lines == ["/device:GPU:0|Stream #7(compute)"]
