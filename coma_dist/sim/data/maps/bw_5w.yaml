# bw_5w: generated once from smac-reference §1, §8; edit as data.
name: bw_5w
roster: bw
allies:
  - {unit: wraith, count: 5, at: [9, 16]}
enemies:
  - {unit: wraith, count: 5, at: [23, 16]}
episode_limit: 70
attack_point: [9, 16]   # enemy attack-move target (null: no order)
unit_type_bits: 0
unit_type_order: [wraith]   # type-id order of the one-hot
map_type: wraiths
map_size: [32, 32]
walkable: [[0, 32, 8, 24]]   # [x0, x1, y0, y1) cell rectangles; 3m-style band y in [8, 24) [M]
sight_range: 5
shoot_range: 5
options:
  reward_kind: coma
notes: >-
  COMA paper 5w: five flying wraiths a side; flyers ignore the pathing grid. Field of view = wraith range 5. Episode limit 70 is our choice.
