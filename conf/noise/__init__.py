"""Config group `noise`: `bands` (DESIGN 2 depth bands) or `fitted` (DESIGN 7)."""
