"""Looking at what was generated: offscreen pictures (matplotlib, optional)."""
