# 3m: generated once from smac-reference §1, §8; edit as data.
name: 3m
roster: sc2
allies:
  - {unit: marine, count: 3, at: [9, 16]}
enemies:
  - {unit: marine, count: 3, at: [23, 16]}
episode_limit: 60
attack_point: [9, 16]   # enemy attack-move target (null: no order)
unit_type_bits: 0
unit_type_order: [marine]   # type-id order of the one-hot
map_type: marines
map_size: [32, 32]
walkable: [[0, 32, 8, 24]]   # [x0, x1, y0, y1) cell rectangles; 3m-style band y in [8, 24) [M]
sight_range: 9
shoot_range: 6
