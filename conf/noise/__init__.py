"""Config group `noise`: `bands` (model §2 depth bands) or `fitted` (model §7)."""
