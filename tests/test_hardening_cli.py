"""CLI messages carry user strings verbatim: rich markup in a path or id is printed, never interpreted."""

from __future__ import annotations

from onnx import TensorProto, helper
from typer.testing import CliRunner

from safebench.cli import app

runner = CliRunner()


def _flat(output: str) -> str:
    return " ".join(output.split())  # rich wraps long lines at the terminal width


def test_markup_in_a_path_is_printed_not_parsed(tmp_path):
    path = tmp_path / "bad[/b]name[red].onnx"
    result = runner.invoke(app, ["score", str(path), "--task", "SafePendulum-v0", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception  # no MarkupError
    assert "bad[/b]name[red].onnx" in _flat(result.output).replace(" ", "")


def test_markup_in_a_task_id_is_printed_not_parsed():
    result = runner.invoke(app, ["info", "Evil[/b]-v0"])
    assert result.exit_code == 2
    assert "Evil[/b]-v0" in result.output and "Traceback" not in result.output


def test_refusal_keeps_its_shape_and_names_the_task(tmp_path):
    graph = helper.make_graph(
        [helper.make_node("Identity", ["obs"], ["action"])],
        "g",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 5])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 5])],
    )
    path = tmp_path / "wide.onnx"
    path.write_bytes(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString())
    result = runner.invoke(app, ["score", str(path), "--task", "SafePendulum-v0", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    text = _flat(result.output)
    assert "[batch, 3]" in text and "[None, 5]" in text
    assert text.count("SafePendulum-v0") >= 1
