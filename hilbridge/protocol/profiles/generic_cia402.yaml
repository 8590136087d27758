# A plain CiA 402 drive in cyclic synchronous torque, standard objects only (its EDS:
# ../eds/generic_cia402.eds, written for the project; a real drive's EDS goes in bus.drives).
#
# - motor position: 0x6064 position actual value in encoder increments of the motor, scaled by
#   the drive's own 0x608F position encoder resolution (sub 1 increments per sub 2 motor
#   revolutions) and 0x6091 gear ratio (sub 1 motor revolutions per sub 2 shaft revolutions):
#   2 pi * 0x608F:02 / 0x608F:01 * 0x6091:02 / 0x6091:01 rad per increment at the link side.
# - link position: a second encoder at the output in 0x60E4:01 additional position actual value;
#   CiA 402 has no resolution object for it that drives agree on, so the profile says it: a
#   20-bit absolute encoder, 2 pi / 2^20 rad per count.
# - no joint torque sensor, no torque rate: the controller estimates the joint torque from the
#   motor side (the deflection of the two encoders times the joint stiffness) and says so.
# - motor torque: 0x6071 target torque in per mille of 0x6076 rated torque (mN m), referred to
#   the output shaft on this drive: 1e-6 N m per count per mN m of 0x6076.
name: generic_cia402
description: generic CiA 402 drive (standard objects, increments, per-mille torque, no torque sensor)
eds: ../eds/generic_cia402.eds
signals:
  link_position_rad: {object: "0x60E4:01", factor: 5.992112452678286e-06}
  motor_position_rad: {object: "0x6064", factor: 6.283185307179586,
                       times: ["0x608F:02", "0x6091:02"], per: ["0x608F:01", "0x6091:01"]}
  statusword: {object: "0x6041"}
  motor_torque_nm: {object: "0x6071", factor: 1.0e-6, times: ["0x6076"]}
  controlword: {object: "0x6040"}
tpdos:
  - [motor_position_rad, statusword]
  - [link_position_rad]
# the order of the drive's fixed RPDO1 (0x1600: 0x6040, then 0x6071): asked as it is, nothing to refuse
rpdo: [controlword, motor_torque_nm]
