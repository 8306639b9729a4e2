# The paper's planar 4-link arm (Xu & Zhou, Sec. 4.1): joints about z, links along x.
# a: the nominal link lengths a_k^n (the law's a_nominal); the true ones are the plant's
# a_true (or true_offsets).  Format: docs/robots.md.
name: planar4
convention: planar
tool: false
base_link: base_link
tip_link: tip
joints:
  - {name: joint1, a: 0.25, velocity: 5.0}
  - {name: joint2, a: 0.25, velocity: 5.0}
  - {name: joint3, a: 0.12, velocity: 5.0}
  - {name: joint4, a: 0.18, velocity: 5.0}
q_ini: [0.0, 0.0, pi/2, 0.0]
