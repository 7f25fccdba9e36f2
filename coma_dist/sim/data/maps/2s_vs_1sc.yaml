# 2s_vs_1sc: generated once from smac-reference §1, §8; edit as data.
name: 2s_vs_1sc
roster: sc2
allies:
  - {unit: stalker, count: 1, at: [11.12, 10.34]}
  - {unit: stalker, count: 1, at: [16.98, 10.37]}
enemies:
  - {unit: spine_crawler, count: 1, at: [13.92, 20.04]}
episode_limit: 300
attack_point: null   # enemy attack-move target (null: no order)
unit_type_bits: 0
unit_type_order: [stalker]   # type-id order of the one-hot
map_type: stalkers
map_size: [32, 32]
walkable: [[8, 20, 8, 20], [10, 18, 20, 22], [12, 16, 22, 24]]   # cliff-ring arena [M][U]
sight_range: 9
shoot_range: 6
notes: >-
  The spine crawler gets no order in SMAC; it is static (speed 0) and only shoots.
