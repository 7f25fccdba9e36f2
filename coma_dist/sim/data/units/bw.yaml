# Brood War roster for the COMA paper maps. APPROXIMATE: from smac-reference §1b (from memory [U])
# and the old pymarl SC1 env's max HP. BW size multipliers (explosive 100/75/50 % vs large/medium/small)
# are expressed as negative per-hit bonuses on the size attribute. Cooldowns are BW frames / 24 in
# seconds; speeds and radii are chosen close to the SC2 successors. Treat every number as approximate.
roster: bw
units:
  marine:
    race: terran
    hp: 40
    shield: 0
    armor: 0
    attributes: [small, bio]
    damage: 6
    hits: 1
    range: 4
    cooldown: 0.625   # 15 frames
    speed: 2.0
    radius: 0.35
    targets_ground: true
    targets_air: true
    max_cd: 15
    sight: 7
  wraith:
    race: terran
    hp: 120
    shield: 0
    armor: 0
    attributes: [large, mech]
    damage: 8         # ground attack (Burst Lasers)
    damage_air: 20    # air attack (Gemini Missiles, explosive)
    hits: 1
    bonus_air: {small: -10, medium: -5}
    range: 5
    cooldown: 0.917   # 22 frames (air); the ground attack is 30 frames, approximated by the same period
    speed: 3.0
    radius: 0.6
    flying: true
    targets_ground: true
    targets_air: true
    max_cd: 15
    sight: 7
  dragoon:
    race: protoss
    hp: 100
    shield: 80
    armor: 1
    attributes: [large, mech]
    damage: 20        # explosive
    hits: 1
    bonus: {small: -10, medium: -5}
    range: 4
    cooldown: 1.25    # 30 frames
    speed: 2.0
    radius: 0.55
    targets_ground: true
    targets_air: true
    max_cd: 30
    sight: 8
  zealot:
    race: protoss
    hp: 100
    shield: 60
    armor: 1
    attributes: [small, bio]
    damage: 8
    hits: 2
    range: 0.1
    cooldown: 0.917   # 22 frames
    speed: 2.0
    radius: 0.4
    targets_ground: true
    targets_air: false
    max_cd: 22
    sight: 7
