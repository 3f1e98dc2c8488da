"""The query service stays light: image queries are resized with PIL (not torch), and rerun is
imported only when an .rrd export is asked for."""

from __future__ import annotations

import subprocess
import sys


def test_the_query_service_imports_neither_torch_nor_rerun() -> None:
    code = (
        "import sys, ovsg.query.app, ovsg.query.grpc_server, ovsg.query.queries, ovsg.query.exports\n"
        "print(sorted(m for m in ('torch', 'rerun', 'open3d') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
