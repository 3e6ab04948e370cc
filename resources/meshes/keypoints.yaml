# The mesh collection's machine-readable manifest (MANIFEST.md has the provenance): each mesh's category,
# file, rotation about +Y (degrees) to the canonical frame (+Y up, facing +Z, +X its left), and named keypoints
# in its normalized canonical frame (longest side 1). Written by scripts/keypoints.py; pictures in docs/keypoints/.
blub:
  category: fish
  file: fish/blub.glb
  keypoints:
    dorsal: [0.0, 0.3004, 0.1438]
    fin_left: [0.2446, -0.1991, -0.0221]
    fin_right: [-0.2446, -0.1991, -0.0221]
    nose: [0.0, -0.0917, 0.5]
    tail_bottom: [0.0, -0.2142, -0.3582]
    tail_top: [0.0, 0.0936, -0.4611]
    ventral: [0.0, -0.2339, 0.1364]
  rotate_y: 0.0
bob_duck:
  category: birds
  file: birds/bob_duck.glb
  keypoints:
    beak: [-0.0, 0.1053, 0.5]
    head_top: [-0.0, 0.262, 0.2455]
    tail: [0.0, -0.1159, -0.5]
    wing_left: [0.3942, -0.1329, -0.0891]
    wing_right: [-0.3942, -0.1329, -0.0891]
  rotate_y: 90.0
cesium_man:
  category: humanoids
  file: humanoids/cesium_man.glb
  keypoints:
    foot_left: [0.0543, -0.5, 0.0199]
    foot_right: [-0.0543, -0.5, 0.0199]
    hand_left: [0.3778, 0.0158, 0.0977]
    hand_right: [-0.3778, 0.0158, 0.0977]
    head_top: [-0.0, 0.5, 0.0648]
    nose: [0.1063, 0.3881, 0.0704]
  rotate_y: 0.0
kenney_character:
  category: humanoids
  file: humanoids/kenney_character.glb
  keypoints:
    foot_left: [0.1667, -0.4583, 0.0896]
    foot_right: [-0.1667, -0.4583, 0.0896]
    hand_left: [0.5, -0.1979, -0.0771]
    hand_right: [-0.5, -0.1979, -0.0771]
    head_top: [0.0417, 0.4583, 0.0271]
    nose: [0.0417, 0.4167, 0.0687]
  rotate_y: 0.0
khronos_fox:
  category: quadrupeds
  file: quadrupeds/khronos_fox.glb
  keypoints:
    ear_left: [0.0814, 0.2554, 0.3965]
    ear_right: [-0.0814, 0.2554, 0.3965]
    foot_back_left: [0.0602, -0.2553, -0.137]
    foot_back_right: [-0.0602, -0.2553, -0.137]
    foot_front_left: [0.0544, -0.2509, 0.2202]
    foot_front_right: [-0.0544, -0.2509, 0.2202]
    head_top: [-0.0, 0.2213, 0.3355]
    nose: [-0.0, 0.0926, 0.5]
    tail_tip: [0.0, -0.1642, -0.4844]
  rotate_y: 0.0
quaternius_bird:
  category: birds
  file: birds/quaternius_bird.glb
  keypoints:
    beak: [0.0012, 0.0985, 0.5]
    head_top: [0.0005, 0.2138, 0.3352]
    tail: [0.0005, 0.1473, -0.5]
    wing_left: [0.2623, 0.0918, -0.0112]
    wing_right: [-0.2623, 0.0918, -0.0112]
  rotate_y: 0.0
quaternius_cat:
  category: quadrupeds
  file: quadrupeds/quaternius_cat.glb
  keypoints:
    ear_left: [0.0676, 0.215, 0.3598]
    ear_right: [-0.0676, 0.215, 0.3598]
    foot_back_left: [0.0985, -0.3859, -0.3333]
    foot_back_right: [-0.0985, -0.3859, -0.3333]
    foot_front_left: [0.0774, -0.3759, 0.1833]
    foot_front_right: [-0.0577, -0.3729, 0.178]
    head_top: [0.0, 0.1809, 0.3228]
    nose: [0.0, 0.0741, 0.5]
    tail_tip: [-0.0, 0.3898, -0.4795]
  rotate_y: -90.0
quaternius_chick:
  category: birds
  file: birds/quaternius_chick.glb
  keypoints:
    beak: [0.0044, 0.3771, 0.4451]
    head_top: [0.006, 0.5, 0.2173]
    tail: [-0.0056, 0.1346, -0.4451]
    wing_left: [0.2796, -0.0205, 0.0074]
    wing_right: [-0.2796, 0.0087, -0.0095]
  rotate_y: -90.0
quaternius_cow:
  category: quadrupeds
  file: quadrupeds/quaternius_cow.glb
  keypoints:
    foot_back_left: [0.0921, -0.2672, -0.3432]
    foot_back_right: [-0.0921, -0.2672, -0.3432]
    foot_front_left: [0.1013, -0.271, 0.1588]
    foot_front_right: [-0.1013, -0.271, 0.1588]
    head_top: [0.0, 0.2806, 0.3471]
    nose: [0.0, 0.1323, 0.5]
    tail_tip: [0.0, -0.0711, -0.4854]
  rotate_y: 0.0
quaternius_eagle:
  category: birds
  file: birds/quaternius_eagle.glb
  keypoints:
    beak: [0.0035, 0.0188, 0.2071]
    head_top: [0.0856, 0.0454, 0.0951]
    tail: [-0.0, 0.0102, -0.2071]
    wing_left: [0.5, 0.032, -0.0304]
    wing_right: [-0.5, 0.032, -0.0304]
  rotate_y: 0.0
quaternius_female_dress:
  category: humanoids
  file: humanoids/quaternius_female_dress.glb
  keypoints:
    foot_left: [0.0653, -0.4663, 0.0674]
    foot_right: [-0.0653, -0.4663, 0.0674]
    hand_left: [0.5, 0.2531, -0.0319]
    hand_right: [-0.5, 0.2531, -0.0319]
    head_top: [0.0, 0.4663, -0.0324]
    nose: [0.0, 0.3701, 0.0659]
  rotate_y: 0.0
quaternius_fish1:
  category: fish
  file: fish/quaternius_fish1.glb
  keypoints:
    dorsal: [0.008, 0.167, 0.0572]
    fin_left: [0.0722, 0.0122, 0.1472]
    fin_right: [-0.0722, 0.0122, 0.1472]
    nose: [0.0037, -0.0195, 0.5]
    tail_bottom: [0.0031, -0.1046, -0.4581]
    tail_top: [-0.0012, 0.103, -0.4557]
    ventral: [-0.0032, -0.167, 0.1086]
  rotate_y: 0.0
quaternius_fish2:
  category: fish
  file: fish/quaternius_fish2.glb
  keypoints:
    dorsal: [0.0084, 0.3114, -0.091]
    fin_left: [0.0652, -0.0482, 0.1195]
    fin_right: [-0.0652, -0.0482, 0.1195]
    nose: [0.0349, -0.0689, 0.5]
    tail_bottom: [0.0, -0.2642, -0.4065]
    tail_top: [0.0084, 0.2846, -0.4241]
    ventral: [0.0, -0.3113, 0.0559]
  rotate_y: 0.0
quaternius_fish3:
  category: fish
  file: fish/quaternius_fish3.glb
  keypoints:
    dorsal: [0.0073, 0.2579, 0.1597]
    fin_left: [0.061, -0.0175, 0.3415]
    fin_right: [-0.061, -0.0175, 0.3415]
    nose: [0.0, -0.0348, 0.5]
    tail_bottom: [0.0, -0.1171, -0.404]
    tail_top: [0.0, 0.1247, -0.488]
    ventral: [0.0, -0.2579, 0.1058]
  rotate_y: 0.0
quaternius_fish_2016:
  category: fish
  file: fish/quaternius_fish_2016.glb
  keypoints:
    dorsal: [0.0057, 0.1875, -0.044]
    fin_left: [0.1734, 0.0021, 0.0117]
    fin_right: [-0.1734, -0.1371, 0.0117]
    nose: [0.0057, 0.0065, 0.5]
    tail_bottom: [0.0065, -0.1761, -0.4921]
    tail_top: [0.0065, 0.1177, -0.4921]
    ventral: [0.0057, -0.1875, -0.066]
  rotate_y: 0.0
quaternius_horse:
  category: quadrupeds
  file: quadrupeds/quaternius_horse.glb
  keypoints:
    foot_back_left: [0.0657, -0.3625, -0.3672]
    foot_back_right: [-0.0657, -0.3625, -0.3672]
    foot_front_left: [0.1178, -0.3632, 0.1981]
    foot_front_right: [-0.1178, -0.3632, 0.1981]
    head_top: [0.0, 0.3729, 0.3219]
    nose: [0.0, 0.2047, 0.5]
    tail_tip: [0.0, -0.1486, -0.4211]
  rotate_y: 0.0
quaternius_llama:
  category: quadrupeds
  file: quadrupeds/quaternius_llama.glb
  keypoints:
    foot_back_left: [0.0989, -0.4893, -0.2799]
    foot_back_right: [-0.0989, -0.4893, -0.2799]
    foot_front_left: [0.1184, -0.4908, 0.1354]
    foot_front_right: [-0.1184, -0.4908, 0.1354]
    head_top: [-0.0, 0.4838, 0.2675]
    nose: [-0.0, 0.3556, 0.4196]
    tail_tip: [-0.0, 0.0904, -0.3882]
  rotate_y: 0.0
quaternius_male_casual:
  category: humanoids
  file: humanoids/quaternius_male_casual.glb
  keypoints:
    foot_left: [0.0632, -0.4658, 0.0445]
    foot_right: [-0.0632, -0.4658, 0.0445]
    hand_left: [0.5, 0.2527, -0.0516]
    hand_right: [-0.5, 0.2527, -0.0516]
    head_top: [0.0, 0.4658, -0.0415]
    nose: [-0.0, 0.3714, 0.0415]
  rotate_y: 0.0
quaternius_man:
  category: humanoids
  file: humanoids/quaternius_man.glb
  keypoints:
    foot_left: [0.068, -0.4694, 0.0649]
    foot_right: [-0.068, -0.4694, 0.0649]
    hand_left: [0.5, 0.1881, -0.0288]
    hand_right: [-0.5, 0.1881, -0.0288]
    head_top: [0.0, 0.4695, -0.0113]
    nose: [0.0, 0.3619, 0.0522]
  rotate_y: -90.0
quaternius_pig:
  category: quadrupeds
  file: quadrupeds/quaternius_pig.glb
  keypoints:
    foot_back_left: [0.1335, -0.2155, -0.3264]
    foot_back_right: [-0.1335, -0.2155, -0.3264]
    foot_front_left: [0.1396, -0.2155, 0.1895]
    foot_front_right: [-0.1396, -0.2155, 0.1895]
    head_top: [-0.0, 0.1616, 0.2763]
    nose: [-0.0, 0.0211, 0.5]
    tail_tip: [-0.0, 0.1172, -0.4519]
  rotate_y: 0.0
quaternius_piranha:
  category: fish
  file: fish/quaternius_piranha.glb
  keypoints:
    dorsal: [0.0108, 0.2825, -0.1118]
    fin_left: [0.1367, -0.0997, 0.0239]
    fin_right: [-0.1367, -0.0997, 0.0239]
    nose: [0.013, -0.0217, 0.5]
    tail_bottom: [0.0076, -0.1708, -0.4685]
    tail_top: [0.0076, 0.1666, -0.4607]
    ventral: [0.0112, -0.2825, -0.015]
  rotate_y: 0.0
quaternius_pug:
  category: quadrupeds
  file: quadrupeds/quaternius_pug.glb
  keypoints:
    foot_back_left: [0.1238, -0.3606, -0.2393]
    foot_back_right: [-0.1238, -0.3606, -0.2393]
    foot_front_left: [0.0968, -0.3592, 0.2475]
    foot_front_right: [-0.0968, -0.3592, 0.2475]
    head_top: [0.0, 0.3789, 0.339]
    nose: [0.0, 0.2392, 0.5]
    tail_tip: [0.0, 0.2131, -0.3765]
  rotate_y: 0.0
quaternius_red_fox:
  category: quadrupeds
  file: quadrupeds/quaternius_red_fox.glb
  keypoints:
    foot_back_left: [0.0572, -0.1974, -0.1172]
    foot_back_right: [-0.0611, -0.1974, -0.1172]
    foot_front_left: [0.0554, -0.2118, 0.2093]
    foot_front_right: [-0.0641, -0.2101, 0.2108]
    head_top: [0.0, 0.2077, 0.3681]
    nose: [0.0, 0.0545, 0.5]
    tail_tip: [0.0, -0.0757, -0.4948]
  rotate_y: 180.0
quaternius_shark:
  category: fish
  file: fish/quaternius_shark.glb
  keypoints:
    dorsal: [0.007, 0.1638, -0.0066]
    fin_left: [0.1841, -0.1576, 0.0732]
    fin_right: [-0.1841, -0.1576, 0.0732]
    nose: [0.0, -0.0114, 0.5]
    tail_bottom: [0.0061, -0.1566, -0.4645]
    tail_top: [0.0072, 0.0973, -0.4776]
    ventral: [0.0, -0.133, 0.118]
  rotate_y: 0.0
quaternius_sheep:
  category: quadrupeds
  file: quadrupeds/quaternius_sheep.glb
  keypoints:
    foot_back_left: [0.1364, -0.3556, -0.3357]
    foot_back_right: [-0.1364, -0.3556, -0.3357]
    foot_front_left: [0.1643, -0.3574, 0.1525]
    foot_front_right: [-0.1643, -0.3574, 0.1525]
    head_top: [0.0, 0.3647, 0.306]
    nose: [0.0, 0.2061, 0.5]
    tail_tip: [0.0, 0.2257, -0.463]
  rotate_y: 0.0
quaternius_woman:
  category: humanoids
  file: humanoids/quaternius_woman.glb
  keypoints:
    foot_left: [0.0729, -0.4882, 0.0163]
    foot_right: [-0.0729, -0.4882, 0.0163]
    hand_left: [0.4544, 0.2338, -0.0098]
    hand_right: [-0.4544, 0.2338, -0.0098]
    head_top: [0.0004, 0.5, -0.0125]
    nose: [0.0, 0.3895, 0.0853]
  rotate_y: -90.0
quaternius_zebra:
  category: quadrupeds
  file: quadrupeds/quaternius_zebra.glb
  keypoints:
    foot_back_left: [0.0657, -0.3715, -0.3672]
    foot_back_right: [-0.0657, -0.3715, -0.3672]
    foot_front_left: [0.1178, -0.3722, 0.2241]
    foot_front_right: [-0.1178, -0.3722, 0.2241]
    head_top: [0.0, 0.3639, 0.3661]
    nose: [0.0, 0.1957, 0.5]
    tail_tip: [-0.0, -0.1576, -0.4211]
  rotate_y: 0.0
quaternius_zombie:
  category: humanoids
  file: humanoids/quaternius_zombie.glb
  keypoints:
    foot_left: [0.0724, -0.5, 0.0779]
    foot_right: [-0.0724, -0.5, 0.0779]
    hand_left: [0.4697, 0.2375, -0.0493]
    hand_right: [-0.4697, 0.2375, -0.0493]
    head_top: [-0.0, 0.5, -0.037]
    nose: [-0.0, 0.4175, 0.0313]
  rotate_y: -90.0
spot_cow:
  category: quadrupeds
  file: quadrupeds/spot_cow.glb
  keypoints:
    ear_left: [0.1033, 0.492, 0.2622]
    ear_right: [-0.1033, 0.492, 0.2622]
    foot_back_left: [0.1154, -0.492, -0.3512]
    foot_back_right: [-0.1154, -0.492, -0.3512]
    foot_front_left: [0.1337, -0.4903, 0.0951]
    foot_front_right: [-0.1337, -0.4903, 0.0951]
    head_top: [-0.0, 0.4229, 0.2713]
    nose: [-0.0, 0.1121, 0.5]
    tail_tip: [-0.0381, -0.3634, -0.3524]
  rotate_y: 180.0
