"""A worker stopped by Ctrl-C and the runner's SIGTERM at once cleans up without an error."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""\
    import signal, sys, threading
    from benchmark.study import executors

    def old_stop(signum, frame):  # what the worker did before: SIG_IGN after the first
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise KeyboardInterrupt

    handler = old_stop if sys.argv[1] == "sig_ign" else executors._stop_worker
    executors._running.set()  # as in a worker executing a run (an idle one just exits)
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    both = {signal.SIGINT, signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, both)
    for signum in (signal.SIGINT, signal.SIGTERM):  # to this thread, which blocks them
        signal.pthread_kill(threading.get_ident(), signum)
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, both)  # both arrive before either runs
        for _ in range(100_000):
            pass
    except KeyboardInterrupt:
        pass
    total = 0
    for i in range(100_000):  # the clean-up: Python code that checks for signals
        total += i
    print("clean-up done")
    """)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signal masks")
@pytest.mark.parametrize("variant", ["sig_ign", "worker"])
def test_the_second_stop_signal_does_not_break_the_clean_up(variant: str) -> None:
    done = subprocess.run([sys.executable, "-c", SCRIPT, variant], capture_output=True,
                          text=True, timeout=60)
    if variant == "sig_ign":  # the race this guards against is real on this interpreter
        assert "OSError: Signal 15 ignored due to race condition" in done.stderr
    else:
        assert done.returncode == 0, done.stderr
        assert "clean-up done" in done.stdout and done.stderr == ""
