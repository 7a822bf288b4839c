"""The jobs the command line and the Python API run: prepare, generate, evaluate, regions."""
