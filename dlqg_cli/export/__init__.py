"""``dlqg export``: the compensator as the controller computer runs it (C99, MATLAB .mat, JSON)."""
