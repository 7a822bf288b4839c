"""The ``usdfacekey`` command line: ``main`` (the parser and the dispatch) and one module per subcommand."""
