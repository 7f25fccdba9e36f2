# SC2 engine unit stats in NORMAL-speed game seconds (smac-reference §2a, tag [G]; SMAC _RL copies [M]).
# One agent step = 0.5 normal seconds. Ranges are edge to edge (centre distance <= range + r_i + r_j).
# damage is per hit; bonus is added per hit when the target has the attribute.
# max_cd is SMAC's cooldown normaliser (loops) for the state feature; hp_regen is zerg regeneration per second.
# scan_range is the enemy AI's target-acquisition radius (SMAClite minimum_scan_range, §2b/§7).
roster: sc2
# weapon timing (damage point, cooldown delay, missiles, the zealot's second hit) from the game's own data
# files, each value with its origin there: coma_dist/sim/gamedata.py, docs/simulator.md
timing: sc2_gamedata.yaml
units:
  marine:
    race: terran
    hp: 45
    shield: 0
    armor: 0
    attributes: [light, bio]
    damage: 6
    hits: 1
    range: 5
    cooldown: 0.861
    speed: 2.25
    radius: 0.375
    targets_ground: true
    targets_air: true
    max_cd: 15
    sight: 9
  marauder:
    race: terran
    hp: 125
    shield: 0
    armor: 1
    attributes: [armored, bio]
    damage: 10
    hits: 1
    bonus: {armored: 10}
    range: 6
    cooldown: 1.5
    speed: 2.25
    radius: 0.5625
    targets_ground: true
    targets_air: false
    max_cd: 25
    sight: 10
  medivac:
    race: terran
    hp: 150
    shield: 0
    armor: 1
    attributes: [armored, mech]
    damage: 0
    hits: 0
    range: 4          # heal range, edge to edge [U]
    cooldown: 1.0     # unused (no weapon)
    speed: 2.75       # SMAC's Medivac_RL (stock SC2 2.5) [M]
    radius: 0.75
    flying: true
    healer: true
    targets_ground: false
    targets_air: false
    energy_start: 50
    energy_max: 200
    heal_rate: 9.0    # HP per normal second (12.6 per faster second) [L]
    heal_per_energy: 3.0
    max_cd: 200       # SMAC normalises the medivac's energy by 200
    sight: 11
  stalker:
    race: protoss
    hp: 80
    shield: 80
    armor: 1
    attributes: [armored, mech]
    damage: 13
    hits: 1
    bonus: {armored: 5}
    range: 6
    cooldown: 1.87
    speed: 2.9531
    radius: 0.625
    targets_ground: true
    targets_air: true
    max_cd: 35
    sight: 10
  zealot:
    race: protoss
    hp: 100
    shield: 50
    armor: 1
    attributes: [light, bio]
    damage: 8
    hits: 2
    range: 0.1
    cooldown: 1.2
    speed: 2.25
    radius: 0.5
    targets_ground: true
    targets_air: false
    max_cd: 22
    sight: 9
  colossus:
    race: protoss
    hp: 200
    shield: 150
    armor: 1
    attributes: [armored, mech, massive]
    damage: 10
    hits: 2
    bonus: {light: 5}
    range: 7
    cooldown: 1.5
    speed: 2.25
    radius: 1.0
    targets_ground: true
    targets_air: false
    splash: {kind: line, length: 2.8, width: 0.3}   # SMAClite LASER_BEAM rectangle [L]
    max_cd: 24
    sight: 10
  zergling:
    race: zerg
    hp: 35
    shield: 0
    armor: 0
    attributes: [light, bio]
    damage: 5
    hits: 1
    range: 0.1
    cooldown: 0.696
    speed: 2.9531
    radius: 0.375
    targets_ground: true
    targets_air: false
    hp_regen: 0.2734
    max_cd: 11
    sight: 8
  baneling:
    race: zerg
    hp: 30
    shield: 0
    armor: 0
    attributes: [bio]
    damage: 16        # LotV volatile burst [U]
    hits: 1
    bonus: {light: 19}
    range: 0.25
    cooldown: 1.0     # one-shot: the baneling dies when it bursts
    speed: 2.5
    radius: 0.375
    targets_ground: true
    targets_air: false
    splash: {kind: suicide, radius: 2.2}
    hp_regen: 0.2734
    max_cd: 1
    sight: 8
  hydralisk:
    race: zerg
    hp: 90            # [G]; SMAC's Hydralisk_RL has 80 [M]
    shield: 0
    armor: 0
    attributes: [light, bio]
    damage: 12
    hits: 1
    range: 5
    cooldown: 0.825
    speed: 2.25
    radius: 0.625
    targets_ground: true
    targets_air: true
    hp_regen: 0.2734
    max_cd: 10
    sight: 9
  spine_crawler:
    race: zerg
    hp: 300
    shield: 0
    armor: 2
    attributes: [armored, bio, structure]
    damage: 25
    hits: 1
    bonus: {armored: 5}
    range: 7
    cooldown: 1.85
    speed: 0
    radius: 1.125
    targets_ground: true
    targets_air: false
    hp_regen: 0.2734
    scan_range: 10
    max_cd: 15
    sight: 11
