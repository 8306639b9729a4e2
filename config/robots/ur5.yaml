# Universal Robots UR5, standard DH as Universal Robots publishes it:
# T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).  Velocity limits pi rad/s, position limits
# +-2 pi, masses (kg, link i = child of joint i) from the vendor's figures.
# config/robots/ur5.urdf is generated from this file (docs/robots.md).
name: ur5
convention: standard
base_link: base_link
tip_link: tool0
tool: true
joints:
  - {name: shoulder_pan_joint,  a: 0.0,      d: 0.089159, alpha: pi/2,  lower: -2*pi, upper: 2*pi, velocity: pi, mass: 3.7}
  - {name: shoulder_lift_joint, a: -0.425,   d: 0.0,      alpha: 0.0,   lower: -2*pi, upper: 2*pi, velocity: pi, mass: 8.393}
  - {name: elbow_joint,         a: -0.39225, d: 0.0,      alpha: 0.0,   lower: -2*pi, upper: 2*pi, velocity: pi, mass: 2.275}
  - {name: wrist_1_joint,       a: 0.0,      d: 0.10915,  alpha: pi/2,  lower: -2*pi, upper: 2*pi, velocity: pi, mass: 1.219}
  - {name: wrist_2_joint,       a: 0.0,      d: 0.09465,  alpha: -pi/2, lower: -2*pi, upper: 2*pi, velocity: pi, mass: 1.219}
  - {name: wrist_3_joint,       a: 0.0,      d: 0.0823,   alpha: 0.0,   lower: -2*pi, upper: 2*pi, velocity: pi, mass: 0.1879}
q_ini: [0.0, -1.9, 1.9, -1.57, -1.57, 0.0]
