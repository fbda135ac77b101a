"""The roofline of a jitted program: its FLOP and bytes per scene (XLA's cost analysis, and our own count
from the jaxpr), the device's datasheet ceilings, and the two ceilings measured in the same run (a
dense float32 matmul, a large device-to-device copy).

Our count (``jaxpr_flops``) walks the program's jaxpr: one FLOP per output element of every arithmetic
primitive (``add``, ``mul``, ``exp``, ``sqrt``, ... a transcendental counts as one), one per input
element of a reduction, ``2 M N K`` for a ``dot_general`` and ``2 k_h k_w C_in`` per output element of a
convolution. Comparisons, selects, casts, slices and copies move data and count nothing. Its FLOP are
split by the outermost ``jax.named_scope`` (the reflex's stages: detectors, concurrence, select,
motor_command), so the JSON says where the arithmetic goes. XLA's ``cost_analysis()`` counts its own
way (after fusion and simplification) and also gives ``bytes accessed``: the traffic between fusions,
the figure that bounds a memory-bound program.
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PEAKS", "peak", "jaxpr_flops", "xla_cost", "copy_gbs", "matmul_gflops", "median_time",
           "fractions"]

# Datasheet ceilings by ``device_kind`` prefix: FP32 non-tensor TFLOP/s, memory TB/s.
# Sources: NVIDIA H100 Tensor Core GPU datasheet (H100 SXM5: 67 TFLOP/s FP32, 3.35 TB/s HBM3; H100 PCIe:
# 51, 2.0); NVIDIA H200 Tensor Core GPU product brief (H200 SXM: 67 TFLOP/s FP32, 4.8 TB/s HBM3e).
PEAKS = {
    "NVIDIA H100 80GB HBM3": {"fp32_tflops": 67.0, "mem_tbs": 3.35, "source": "NVIDIA H100 datasheet, SXM5"},
    "NVIDIA H100 PCIe": {"fp32_tflops": 51.0, "mem_tbs": 2.0, "source": "NVIDIA H100 datasheet, PCIe"},
    "NVIDIA H100": {"fp32_tflops": 67.0, "mem_tbs": 3.35, "source": "NVIDIA H100 datasheet, SXM5"},
    "NVIDIA H200": {"fp32_tflops": 67.0, "mem_tbs": 4.8, "source": "NVIDIA H200 product brief, SXM"},
}

_ELEMENTWISE = {"add", "sub", "mul", "div", "max", "min", "neg", "exp", "exp2", "log", "log1p", "expm1",
                "sqrt", "rsqrt", "cbrt", "pow", "integer_pow", "abs", "sin", "cos", "tan", "atan2", "tanh",
                "logistic", "erf", "square", "rem", "sign", "floor", "ceil", "round", "add_any"}
_REDUCE = {"reduce_sum", "reduce_max", "reduce_min", "reduce_prod", "cumsum", "cummax", "cumprod", "argmax",
           "argmin"}


def peak(device_kind: str):
    """The datasheet entry for ``device_kind`` (longest matching prefix), or None (a CPU)."""
    keys = [k for k in PEAKS if device_kind.startswith(k)]
    return dict(PEAKS[max(keys, key=len)]) if keys else None


def _size(aval):
    return int(np.prod(aval.shape)) if hasattr(aval, "shape") else 1


def _sub_jaxprs(eqn):
    for v in eqn.params.values():
        for j in (v if isinstance(v, (list, tuple)) else (v,)):
            if hasattr(j, "jaxpr") and hasattr(j, "consts"):  # ClosedJaxpr
                yield j.jaxpr
            elif hasattr(j, "eqns"):
                yield j


def _eqn_flops(eqn):
    name = eqn.primitive.name
    if name in _ELEMENTWISE:
        return sum(_size(v.aval) for v in eqn.outvars)
    if name in _REDUCE:
        return sum(_size(v.aval) for v in eqn.invars)
    if name == "dot_general":
        (lc, _), _ = eqn.params["dimension_numbers"]
        k = int(np.prod([eqn.invars[0].aval.shape[d] for d in lc])) if lc else 1
        return 2 * _size(eqn.outvars[0].aval) * k
    if name == "conv_general_dilated":
        rhs = eqn.invars[1].aval.shape
        dn = eqn.params["dimension_numbers"]
        spatial = int(np.prod([rhs[d] for d in dn.rhs_spec[2:]]))
        c_in = rhs[dn.rhs_spec[1]]
        return 2 * _size(eqn.outvars[0].aval) * spatial * c_in // eqn.params["feature_group_count"]
    return 0


def _walk(jaxpr, scope, out, mult=1):
    for eqn in jaxpr.eqns:
        s = scope or str(eqn.source_info.name_stack).split("/")[0] or None  # a jit's call has no scope
        n = mult
        if eqn.primitive.name == "scan":
            n = mult * int(eqn.params["length"])
        elif eqn.primitive.name == "while":
            n = mult  # trip count unknown: counted once (the reflex's lane program has none)
        key = s or "unscoped"
        out[key] = out.get(key, 0) + n * _eqn_flops(eqn)
        for sub in _sub_jaxprs(eqn):
            _walk(sub, s, out, n)
    return out


def jaxpr_flops(fn, *args) -> dict:
    """Our FLOP count of ``fn(*args)`` by outermost named scope, and ``"total"``."""
    closed = jax.make_jaxpr(fn)(*args)
    by = _walk(closed.jaxpr, None, {})
    by = {k: float(v) for k, v in sorted(by.items(), key=lambda kv: -kv[1]) if v}
    by["total"] = float(sum(by.values()))
    return by


def xla_cost(compiled) -> dict:
    """``{"flops", "bytes_accessed", "transcendentals"}`` from ``compiled.cost_analysis()`` (None where
    the backend gives none), and the temp memory XLA assigned (``temp_bytes``)."""
    try:
        cost = compiled.cost_analysis()
    except Exception:  # some backends have none
        cost = None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    cost = cost or {}
    out = {"flops": cost.get("flops"), "bytes_accessed": cost.get("bytes accessed"),
           "transcendentals": cost.get("transcendentals")}
    try:
        out["temp_bytes"] = compiled.memory_analysis().temp_size_in_bytes
    except Exception:
        out["temp_bytes"] = None
    return {k: (float(v) if v is not None else None) for k, v in out.items()}


def median_time(fn, min_repeats: int, min_seconds: float, max_repeats: int = 1000) -> tuple[float, int]:
    """Median wall time of ``fn()`` (which must block) over at least ``min_repeats`` calls and
    ``min_seconds``."""
    times, start = [], time.perf_counter()
    while len(times) < min_repeats or (time.perf_counter() - start < min_seconds and len(times) < max_repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), len(times)


def matmul_gflops(n: int, repeats: int) -> float:
    """Dense float32 ``n x n @ n x n`` rate on the default device, GFLOP/s (median of repeats; default
    precision, which on a GPU may use TF32 tensor cores: reported as measured)."""
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    f(a, b).block_until_ready()
    t, _ = median_time(lambda: f(a, b).block_until_ready(), repeats, 0.5)
    return 2 * n ** 3 / t / 1e9


def copy_gbs(nbytes: int, repeats: int) -> float:
    """Device memory bandwidth, GB/s: ``y = x + 1`` over ``nbytes`` of float32 (bytes read plus bytes
    written over the median time)."""
    n = max(1, nbytes // 4)
    x = jax.random.uniform(jax.random.PRNGKey(2), (n,), jnp.float32)
    f = jax.jit(lambda v: v + 1.0)
    f(x).block_until_ready()
    t, _ = median_time(lambda: f(x).block_until_ready(), repeats, 0.5)
    return 2 * 4 * n / t / 1e9


def fractions(scenes_per_s: float, flops_per_scene, bytes_per_scene, device_kind: str, matmul: float,
              copy: float) -> dict:
    """Achieved rates at ``scenes_per_s`` and their fractions of the datasheet and measured ceilings."""
    out = {}
    pk = peak(device_kind)
    if flops_per_scene:
        gf = scenes_per_s * flops_per_scene / 1e9
        out["achieved_gflops"] = gf
        out["of_matmul_rate"] = gf / matmul if matmul else None
        out["of_fp32_peak"] = gf / (pk["fp32_tflops"] * 1e3) if pk else None
    if bytes_per_scene:
        gb = scenes_per_s * bytes_per_scene / 1e9
        out["achieved_gbs"] = gb
        out["of_copy_bandwidth"] = gb / copy if copy else None
        out["of_memory_peak"] = gb / (pk["mem_tbs"] * 1e3) if pk else None
    if pk and flops_per_scene and bytes_per_scene:  # the larger of the two times is the floor
        floor = max(flops_per_scene / (pk["fp32_tflops"] * 1e12), bytes_per_scene / (pk["mem_tbs"] * 1e12))
        out["roofline_scenes_per_s_datasheet"] = 1.0 / floor
    if flops_per_scene and bytes_per_scene and matmul and copy:
        floor = max(flops_per_scene / (matmul * 1e9), bytes_per_scene / (copy * 1e9))
        out["roofline_scenes_per_s_measured"] = 1.0 / floor
    return out
