"""The Siconos .dat reader: every file of ../shared/data reads, in the right orientation."""

from pathlib import Path

import numpy as np
import pytest

from lcp_basal.problems import LCP, MLCP, LinearMCP
from lcp_basal.siconos import SiconosFormatError, read_lcp, read_mlcp, read_siconos

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
pytestmark = pytest.mark.skipif(not DATA.is_dir(),
                                reason=f"Siconos data folder {DATA} is absent")

FILES = sorted(DATA.glob("*/*.dat")) if DATA.is_dir() else []
GOOD = [f for f in FILES if f.name != "Rectangular_mlcp.dat"]

# Reference solutions from the READMEs (each checks the column-major reading of its matrix)
REFERENCE = {
    "lcp/lcp_deudeu.dat": [4 / 3, 7 / 3],
    "lcp/lcp_ortiz.dat": [2 / 3, 0, 1 / 3, 0],
    "lcp/lcp_trivial.dat": [1 / k for k in range(1, 10)],
    "lcp/lcp_CPS_2.dat": [0, 1, 3],
    "lcp/lcp_CPS_4.dat": [2, 2, 2, 92],
    "lcp/lcp_CPS_4bis.dat": [3, 3, 0, 83],
    "lcp/lcp_exp_murty2.dat": [0, 0, 0, 0, 0, 64],
    "lcp/lcp_inf_sol_perturbed.dat": [1, 0, 1e-4],
    "lcp/lcp_Pang_isolated_sol.dat": [1, 0, 0],
    "mcp/step_2x2.dat": [0.5, 0],
    "mcp/step_4x4.dat": [1, 0.5, 0.1, 0.1],
    "mcp/relay_2x2.dat": [0.5, -0.5],
    "mcp/relay_4x4.dat": [1, 0.5, -0.5, -1],
    "mcp/relay_simple2.dat": [1, 1],
}


@pytest.mark.parametrize("path", GOOD, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_file_reads(path):
    p = read_siconos(path)
    kind = {"lcp": LCP, "mlcp": MLCP, "mcp": LinearMCP}[path.parent.name]
    assert isinstance(p, kind)
    assert np.all(np.isfinite(p.q)) and p.M.shape == (p.n, p.n)


@pytest.mark.parametrize("name, z", sorted(REFERENCE.items()))
def test_reference_solutions_solve_the_read_problem(name, z):
    p = read_siconos(DATA / name)
    assert p.residuals(np.array(z, dtype=float)).natural < 1e-12


def test_column_major_and_trailing_comment():
    p = read_lcp(DATA / "lcp" / "lcp_exp_murty2.dat")    # comment lines after q
    assert np.array_equal(p.M, np.triu(2 * np.ones((6, 6)), 1) + np.eye(6))
    assert p.q.tolist() == [-126, -124, -120, -112, -96, -64]


@pytest.mark.parametrize("name", ["lcp_deudeu", "lcp_ortiz", "lcp_trivial"])
def test_sparse_block_storage_matches_dense(name):
    dense = read_lcp(DATA / "lcp" / f"{name}.dat")
    block = read_lcp(DATA / "lcp" / f"{name}_block.dat")
    assert np.array_equal(dense.M, block.M) and np.array_equal(dense.q, block.q)


def test_mlcp_blocks_and_sizes():
    p = read_mlcp(DATA / "mlcp" / "deudeu_mlcp.dat")
    assert (p.n_free, p.n_comp) == (1, 1)
    A, B, C, D, a, b = p.blocks()
    assert (A.item(), B.item(), C.item(), D.item(), a.item(), b.item()) == (1, 1, -1, 0, -1, 1)
    buck = read_mlcp(DATA / "mlcp" / "Buck2_mlcp.dat")
    assert (buck.n_free, buck.n_comp) == (20, 12)


def test_relay_bounds():
    p = read_siconos(DATA / "mcp" / "step_4x4.dat")
    assert np.allclose(p.lb, 0.1) and np.allclose(p.ub, 1.0)


def test_rectangular_mlcp_is_refused():
    with pytest.raises(SiconosFormatError, match=r"needs a square 2x2 matrix, the file has 3x2"):
        read_siconos(DATA / "mlcp" / "Rectangular_mlcp.dat")


def test_inconsistent_storage_types_are_caught(tmp_path):
    tok = (DATA / "mlcp" / "deudeu_mlcp.dat").read_text().split()
    # header 4 + blocksRows 3 + kinds 2 + matrix header 5 + 4 values + q 2 -> A is token 20
    tok[20] = "7.5"
    bad = tmp_path / "bad_mlcp.dat"
    bad.write_text(" ".join(tok))
    with pytest.raises(SiconosFormatError, match="disagree by 6.5"):
        read_siconos(bad)
    assert read_mlcp(bad, check_blocks=False).M[0, 0] == 1.0


def test_truncated_file_and_unknown_layout(tmp_path):
    short = tmp_path / "lcp_short.dat"
    short.write_text("3 0 3 3 3 3 1 2 3")
    with pytest.raises(SiconosFormatError, match="file ends while reading the dense matrix"):
        read_siconos(short)
    odd = tmp_path / "problem.dat"
    odd.write_text("1 0 1 1 1 1 2 -1")
    with pytest.raises(SiconosFormatError, match="pass kind= one of"):
        read_siconos(odd)
    assert read_siconos(odd, kind="lcp").M.item() == 2.0
    with pytest.raises(ValueError, match="kind = 'qp'"):
        read_siconos(odd, kind="qp")
