# Agents of one kind (model §13: `same` = every agent uses the configured sensing).
kind: same              # same (every agent uses `sensing`, as without a team) | a team's name
                        # (conf/team/: ground_aerial); a team's J is the length of `agents`
agents: []              # sensor per agent slot: ground | aerial (model §13); empty for same
scales: []              # noise scale c_j per agent (its variances times c_j); empty = all 1
speeds: []              # speed of agent j as a multiple of sim.speed; empty = all 1
aerial_range: null      # aerial actions: cells within this many cells (Chebyshev); null = all
