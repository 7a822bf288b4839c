import signal
import sys
from pathlib import Path

# Test helpers (shared_data, synthetic) live beside the tests.
sys.path.insert(0, str(Path(__file__).resolve().parent))

# A shell without job control starts background commands (`pytest ... &`) with SIGINT ignored, and
# children inherit that: the interrupt tests' commands would never see their SIGINT (exit 0, not
# 130). A handler (not an ignore) is reset to the default at exec, so the children get Python's.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
