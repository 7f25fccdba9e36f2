# 2s3z: generated once from smac-reference §1, §8; edit as data.
name: 2s3z
roster: sc2
allies:
  - {unit: stalker, count: 2, at: [9, 16]}
  - {unit: zealot, count: 3, at: [9, 16]}
enemies:
  - {unit: stalker, count: 2, at: [23, 16]}
  - {unit: zealot, count: 3, at: [23, 16]}
episode_limit: 120
attack_point: [9, 16]   # enemy attack-move target (null: no order)
unit_type_bits: 2
unit_type_order: [stalker, zealot]   # type-id order of the one-hot (allies)
enemy_unit_type_order: [zealot, stalker]   # SMAC numbers enemy types by SC2 id (zealot 73 < stalker 74)
map_type: stalkers_and_zealots
map_size: [32, 32]
walkable: [[0, 32, 8, 24]]   # [x0, x1, y0, y1) cell rectangles; 3m-style band y in [8, 24) [M]
sight_range: 9
shoot_range: 6
