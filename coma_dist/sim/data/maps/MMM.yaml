# MMM: generated once from smac-reference §1, §8; edit as data.
name: MMM
roster: sc2
allies:
  - {unit: marauder, count: 2, at: [9, 16]}
  - {unit: marine, count: 7, at: [9, 16]}
  - {unit: medivac, count: 1, at: [9, 16]}
enemies:
  - {unit: marauder, count: 2, at: [23, 16]}
  - {unit: marine, count: 7, at: [23, 16]}
  - {unit: medivac, count: 1, at: [23, 16]}
episode_limit: 150
attack_point: [9, 16]   # enemy attack-move target (null: no order)
unit_type_bits: 3
unit_type_order: [marauder, marine, medivac]   # type-id order of the one-hot
enemy_unit_type_order: [marauder, marine, medivac]   # SMAC maps enemy marauder 0, marine 1, medivac 2 too
map_type: MMM
map_size: [32, 32]
walkable: [[0, 32, 8, 24]]   # [x0, x1, y0, y1) cell rectangles; 3m-style band y in [8, 24) [M]
sight_range: 9
shoot_range: 6
notes: >-
  Slots follow SMAC's type order (marauder, marine, medivac). MMM end rules: only ally medivacs left is a loss; only an enemy medivac left is a win.
