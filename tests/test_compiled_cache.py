"""numba's on-disk cache and functions inlined from another file: numba invalidates a cached
function when its own file changes only, so a kernel that inlines a ``register_jitable`` body of
another module would load and run the old body after that module was edited.
:func:`lcp_basal._compiled.drop_stale_caches` keeps a hash of every source beside the cache;
this test edits the inlined module between two processes and checks the new body runs."""

import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("numba")

KERNEL = textwrap.dedent("""
    import sys
    import numba
    from numba.extending import register_jitable
    import body
    register_jitable(body.value)

    @numba.njit(cache=True)
    def kernel():
        return body.value()

    if sys.argv[1] == "guard":
        from lcp_basal import _compiled
        _compiled.drop_stale_caches([kernel], inlined=(body,))
    print(kernel())
""")


def _run(folder, mode):
    out = subprocess.run([sys.executable, "kernel.py", mode], cwd=folder, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.split()[-1])


@pytest.mark.parametrize("mode, after_edit", [("plain", 1), ("guard", 2)])
def test_an_edit_of_an_inlined_module_reaches_the_cached_kernel(tmp_path, mode, after_edit):
    (tmp_path / "kernel.py").write_text(KERNEL)
    (tmp_path / "body.py").write_text("def value():\n    return 1\n")
    assert _run(tmp_path, mode) == 1
    (tmp_path / "body.py").write_text("def value():\n    return 2\n")
    # without the guard numba serves the stale machine code (the hazard); with it, the new body
    assert _run(tmp_path, mode) == after_edit
