# @package _global_
# A GUTS field team of 8 (model §13): six ground robots and two aerial robots
# (twice as fast); J follows the team.
J: 8                    # J follows the team
team:
  kind: guts8
  agents: [ground, ground, ground, aerial, ground, ground, ground, aerial]
  scales: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  speeds: [1.0, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0, 2.0]
  aerial_range: null
