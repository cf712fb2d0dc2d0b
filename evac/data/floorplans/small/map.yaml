name: small
image: map.png
resolution: 0.25
origin: [0.0, 0.0, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
mode: trinary
exits:
- name: W
  rect: [0.0, 6.5, 0.25, 8.0]
- name: E
  rect: [23.75, 6.5, 24.0, 8.0]
doors:
- name: S1
  rect: [3.375, 5.749999, 4.875, 6.000001]
- name: S2
  rect: [11.375, 5.749999, 12.875, 6.000001]
- name: S3
  rect: [19.125, 5.749999, 20.625, 6.000001]
- name: N1
  rect: [3.375, 8.499999, 4.875, 8.750001]
- name: N2
  rect: [11.375, 8.499999, 12.875, 8.750001]
- name: N3
  rect: [19.125, 8.499999, 20.625, 8.750001]
