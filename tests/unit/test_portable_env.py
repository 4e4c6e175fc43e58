"""``make test-portable``'s masks took effect (another machine, simulated on this one): glibc's, numpy's and
OpenBLAS's dispatch held at x86-64-v2 (no FMA, AVX2, AVX-512), numba building for a generic x86-64 into its own
cache. Each library ignores a mask it does not understand (a misspelt glibc tunable, a numpy target name from
another release, an OpenBLAS core it does not know), and the portable run would then be this machine's run again
and pass for the wrong reason: these tests fail instead. Outside that target (``HRC_AUV_PORTABLE`` unset) they
are skipped; the parsers they rely on are tested either way."""

from __future__ import annotations

import ctypes
import glob
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.portable

PORTABLE = os.environ.get("HRC_AUV_PORTABLE") == "1"
needs_portable = pytest.mark.skipif(not PORTABLE, reason="checks make test-portable's environment "
                                                          "(HRC_AUV_PORTABLE=1); this run is native")
LD_SO = "/lib64/ld-linux-x86-64.so.2"
# the features of x86-64-v3 and -v4 ``make test-portable`` masks: (features index, register index, bit) of
# glibc's "active" words in ``ld.so --list-diagnostics``: index 0 is
# CPUID leaf 1, index 1 leaf 7 (subleaf 0); registers eax, ebx, ecx, edx
MASKED_BITS = {"FMA": (0, 2, 12), "AVX": (0, 2, 28), "AVX2": (1, 1, 5), "AVX512F": (1, 1, 16),
               "AVX512DQ": (1, 1, 17), "AVX512CD": (1, 1, 28), "AVX512BW": (1, 1, 30), "AVX512VL": (1, 1, 31)}
# the kernels OpenBLAS picks on a CPU with AVX2 or AVX-512 (the ones the mask must keep it from)
OPENBLAS_WIDE = {"haswell", "zen", "skylakex", "cooperlake", "sapphirerapids"}


def ld_diagnostics(env: dict[str, str]) -> dict[str, str]:
    """``ld.so --list-diagnostics`` run with ``env``, as key -> value."""
    out = subprocess.run([LD_SO, "--list-diagnostics"], env=env, capture_output=True, text=True, check=True,
                         timeout=30).stdout
    return parse_diagnostics(out)


def parse_diagnostics(text: str) -> dict[str, str]:
    rows = {}
    for line in text.splitlines():
        key, sep, value = line.partition("=")
        if sep:
            rows[key.strip()] = value.strip().strip('"')
    return rows


def active_bit(diag: dict[str, str], feature: str) -> bool:
    index, reg, bit = MASKED_BITS[feature]
    key = f"x86.cpu_features.features[0x{index:x}].active[0x{reg:x}]"
    if key not in diag:
        raise AssertionError(f"ld.so --list-diagnostics has no {key}: {sorted(diag)[:5]}...")
    return bool(int(diag[key], 16) >> bit & 1)


def hwcaps_active(diag: dict[str, str]) -> list[str]:
    """The glibc-hwcaps subdirectories (x86-64-v4, -v3, -v2) glibc would load from: the CPU level it sees."""
    names = diag["dl_hwcaps_subdirs"].split(":")
    mask = int(diag["dl_hwcaps_subdirs_active"], 16)
    return [n for k, n in enumerate(names) if mask >> k & 1]


def openblas_cores() -> dict[str, str]:
    """The kernel each OpenBLAS loaded in this process chose (numpy's and scipy's: numba's matrix products go
    through scipy's). The libraries are already loaded: dlopen hands back the same copy."""
    import numpy
    import scipy

    cores = {}
    for pkg in (numpy, scipy):
        for path in glob.glob(str(Path(pkg.__file__).parent.parent / f"{pkg.__name__}.libs" / "libscipy_openblas*.so")):
            lib = ctypes.CDLL(path)
            for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename"):
                fn = getattr(lib, name, None)
                if fn is not None:
                    fn.restype = ctypes.c_char_p
                    cores[Path(path).name] = fn().decode()
    return cores


def test_the_diagnostics_parser_reads_the_active_words() -> None:
    text = ('dl_hwcaps_subdirs="x86-64-v4:x86-64-v3:x86-64-v2"\ndl_hwcaps_subdirs_active=0x4\n'
            "x86.cpu_features.features[0x0].active[0x2]=0x6ed82203\n"
            "x86.cpu_features.features[0x1].active[0x1]=0x21ac0308\n")
    diag = parse_diagnostics(text)
    assert hwcaps_active(diag) == ["x86-64-v2"]
    assert not any(active_bit(diag, f) for f in MASKED_BITS)
    unmasked = parse_diagnostics(text.replace("0x6ed82203", "0x7ed83203").replace("0x21ac0308", "0xf1af0328"))
    assert all(active_bit(unmasked, f) for f in MASKED_BITS)
    with pytest.raises(AssertionError, match=r"no x86\.cpu_features"):
        active_bit({}, "FMA")


@needs_portable
def test_glibc_sees_no_fma_avx2_or_avx512() -> None:
    assert "glibc.cpu.hwcaps=" in os.environ.get("GLIBC_TUNABLES", ""), "GLIBC_TUNABLES not set"
    diag = ld_diagnostics(dict(os.environ))
    on = [f for f in MASKED_BITS if active_bit(diag, f)]
    assert not on, f"glibc still uses {on} under GLIBC_TUNABLES={os.environ['GLIBC_TUNABLES']}"
    assert hwcaps_active(diag) in (["x86-64-v2"], []), hwcaps_active(diag)


@needs_portable
def test_numpy_dispatches_to_its_baseline_only() -> None:
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    on = [t for t in __cpu_dispatch__ if __cpu_features__.get(t)]
    assert not on, f"numpy still dispatches to {on} (NPY_DISABLE_CPU_FEATURES=" \
                   f"{os.environ.get('NPY_DISABLE_CPU_FEATURES')!r})"
    assert not any(__cpu_features__.get(f) for f in ("X86_V3", "X86_V4", "AVX512_SKX")), __cpu_features__
    # numpy only warns (an ImportWarning, hidden by default) about a name it cannot disable: make it an error
    proc = subprocess.run([sys.executable, "-W", "error::ImportWarning", "-c", "import numpy"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]


@needs_portable
def test_openblas_runs_a_kernel_without_avx2() -> None:
    want = os.environ.get("OPENBLAS_CORETYPE", "")
    cores = openblas_cores()
    assert want and cores, (want, cores)
    for lib, core in cores.items():
        assert core.lower() == want.lower() and core.lower() not in OPENBLAS_WIDE, (lib, core, want)


@needs_portable
def test_numba_builds_for_a_generic_cpu_into_its_own_cache() -> None:
    import numba
    from numba.core import config

    assert config.CPU_NAME == "generic" and config.CPU_FEATURES == "", (config.CPU_NAME, config.CPU_FEATURES)
    cache = Path(config.CACHE_DIR)
    assert config.CACHE_DIR and re.search("generic", cache.name), config.CACHE_DIR

    @numba.njit(cache=False)
    def fma_candidate(a: float, b: float, c: float) -> float:
        return a * b + c

    # a kernel really is compiled for the generic target: no FMA or AVX instruction in its machine code
    fma_candidate(1.0, 2.0, 3.0)
    asm = "\n".join(fma_candidate.inspect_asm().values()).lower()
    assert "vfmadd" not in asm and not re.search(r"\bv(mov|add|mul)[a-z]*\s+%[xyz]mm", asm), asm[:2000]
