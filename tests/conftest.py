import sys
from pathlib import Path

# Test helpers (shared_data, synthetic) live beside the tests.
sys.path.insert(0, str(Path(__file__).resolve().parent))
