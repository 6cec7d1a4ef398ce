"""Package layout and command-line basics."""

from __future__ import annotations

import ast
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from wheelrail_monitor import cli

ROOT = Path(__file__).resolve().parent.parent


def test_package_xml_is_format3_ament_python() -> None:
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "wheelrail_monitor"
    assert root.find("export/build_type").text == "ament_python"  # type: ignore[union-attr]
    deps = {e.text for e in root.findall("exec_depend")}
    for dep in (
        "rclpy",
        "sensor_msgs",
        "std_msgs",
        "diagnostic_msgs",
        "rosgraph_msgs",
        "python3-numpy",
        "python3-scipy",
    ):
        assert dep in deps


#: rosdep keys of the Python packages whose key is not ``python3-<module>``.
ROSDEP_KEYS = {"skfuzzy": "python3-skfuzzy-pip", "mcap": "python3-mcap-pip", "PIL": "python3-pil"}


def _rosdep_key(module: str) -> str:
    ros = module in ("rclpy", "ament_index_python", "rosidl_parser") or module.endswith(
        ("_msgs", "_srvs", "_interfaces")
    )
    return module if ros else ROSDEP_KEYS.get(module, f"python3-{module}")


def test_package_xml_declares_every_package_the_code_imports() -> None:
    imported: dict[str, str] = {}
    for src in sorted((ROOT / "wheelrail_monitor").rglob("*.py")):
        for node in ast.walk(ast.parse(src.read_text(encoding="utf-8"))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module]
                if isinstance(node, ast.ImportFrom) and node.module and not node.level
                else []
            )
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "wheelrail_monitor":
                    imported.setdefault(top, str(src.relative_to(ROOT)))
    deps = {e.text for e in ET.parse(ROOT / "package.xml").getroot().findall("exec_depend")}
    missing = {_rosdep_key(m): where for m, where in imported.items() if _rosdep_key(m) not in deps}
    assert missing == {}


def test_ament_layout_files() -> None:
    assert (ROOT / "resource" / "wheelrail_monitor").is_file()
    assert (ROOT / "wheelrail_monitor" / "py.typed").is_file()
    cfg = (ROOT / "setup.cfg").read_text()
    assert "script_dir=$base/lib/wheelrail_monitor" in cfg
    assert "install_scripts=$base/lib/wheelrail_monitor" in cfg


def test_usage_error_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--duration", "-3"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--duration" in err


def test_console_script_runs_as_module() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "wheelrail_monitor", "--version"], capture_output=True, text=True, check=True
    )
    assert "wheelrail-monitor" in out.stdout
