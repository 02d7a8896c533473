"""The one progress display and warning printer (jaxsync/_console.py)."""
import io

from jaxsync._console import Progress, format_seconds, warn


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_a_log_gets_a_few_lines_the_last_one_complete():
    buf = io.StringIO()
    with Progress(100, label="sweep k1k2", unit=" chunks", stream=buf) as bar:
        for k in range(101):
            bar.update(k)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("sweep k1k2: [") and " 0/100 chunks (0%)" in lines[0]
    assert lines[-1].startswith("sweep k1k2: [" + "#" * 30 + "]") and "100/100 chunks (100%)" in lines[-1] and "ETA 0s" in lines[-1]
    assert 4 <= len(lines) <= 6, lines  # the start, each quarter, the end
    assert "\r" not in buf.getvalue()


def test_a_terminal_gets_one_line_rewritten_then_a_newline():
    buf = _Tty()
    bar = Progress(3, label="tune spectral", stream=buf)
    bar.phase("compiling the optimizer step")
    for k in range(4):
        bar.update(k, text=f"objective={k}")
    bar.close()
    out = buf.getvalue()
    assert out.count("\n") == 1 and out.endswith("\n") and out.count("\r") == 5
    assert "tune spectral: compiling the optimizer step" in out and "3/3 (100%)" in out and "objective=3" in out


def test_disabled_prints_nothing_and_warn_is_one_line(capsys):
    buf = io.StringIO()
    bar = Progress(5, False, stream=buf)
    bar.phase("compiling")
    bar.update(5)
    assert buf.getvalue() == ""
    warn("D2 is not positive")
    assert capsys.readouterr().err == "jaxsync: warning: D2 is not positive\n"
    assert [format_seconds(s) for s in (4.4, 187, 3723)] == ["4s", "3:07", "1:02:03"]
