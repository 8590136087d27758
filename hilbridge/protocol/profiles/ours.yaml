# The hilbridge joint drive (DLR-like: link-side encoder, motor encoder, joint torque sensor),
# its manufacturer objects 0x2000 and 0x2020-0x2023 and their fixed resolutions. This is the
# behaviour of hilbridge before drive profiles existed, written down: every factor is the one of
# hilbridge/protocol/signal_table.py (positions 2 pi / 2^20 rad per count).
name: ours
description: hilbridge joint drive (manufacturer objects, link-side sensors, joint torque sensor)
eds: ../eds/hilbridge_joint.eds
signals:
  link_position_rad: {object: "0x2020", factor: 5.992112452678286e-06}
  motor_position_rad: {object: "0x2021", factor: 5.992112452678286e-06}
  joint_torque_nm: {object: "0x2022", factor: 0.01}
  joint_torque_rate_nm_per_s: {object: "0x2023", factor: 0.1}
  statusword: {object: "0x6041"}
  # CiA 402 current actual value: per mille of 0x6075 motor rated current (mA) -> 1e-6 A per count per mA
  motor_current_a: {object: "0x6078", factor: 1.0e-6, times: ["0x6075"]}
  motor_torque_nm: {object: "0x2000", factor: 0.01}
  controlword: {object: "0x6040"}
tpdos:
  - [link_position_rad, motor_position_rad, joint_torque_nm]
  - [joint_torque_rate_nm_per_s, statusword]
rpdo: [motor_torque_nm, controlword]
