# 3s_vs_5z: generated once from smac-reference §1, §8; edit as data.
name: 3s_vs_5z
roster: sc2
allies:
  - {unit: stalker, count: 3, at: [9, 16]}
enemies:
  - {unit: zealot, count: 5, at: [23, 16]}
episode_limit: 250
attack_point: [9, 16]   # enemy attack-move target (null: no order)
unit_type_bits: 0
unit_type_order: [stalker]   # type-id order of the one-hot
map_type: stalkers
map_size: [32, 32]
walkable: [[0, 32, 0, 32]]   # a single level everywhere [M]
sight_range: 9
shoot_range: 6
