#include "services/common/pose_proto.h"

namespace flare::services {

void PoseToProto(const Pose& pose, v1::Pose* proto) {
  v1::Vector3* p = proto->mutable_position_m();
  p->set_x_m(pose.p.x());
  p->set_y_m(pose.p.y());
  p->set_z_m(pose.p.z());
  v1::Quaternion* q = proto->mutable_orientation_wxyz();
  q->set_w(pose.q.w());
  q->set_x(pose.q.x());
  q->set_y(pose.q.y());
  q->set_z(pose.q.z());
}

Pose PoseFromProto(const v1::Pose& proto) {
  Pose out;
  out.p = Eigen::Vector3d(proto.position_m().x_m(), proto.position_m().y_m(), proto.position_m().z_m());
  out.q = Eigen::Quaterniond(proto.orientation_wxyz().w(), proto.orientation_wxyz().x(), proto.orientation_wxyz().y(),
                             proto.orientation_wxyz().z());
  return out;
}

}  // namespace flare::services
