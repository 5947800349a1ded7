#pragma once
/// \file RgbdScene.h
/// The room scene: walls, floor, ceiling and rigid objects made of boxes, each face with its own
/// procedural texture, and a CPU ray caster that renders depth, colour and object ids.

#include <dekf/simulation/rgbd/RgbdScenario.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <string>
#include <vector>

namespace dekf::sim
{
/// Ids of the label images (`<stem>_gt_labels/*.png`): what each pixel shows.
namespace label
{
constexpr uint16_t kNone = 0;  ///< nothing (never rendered inside a closed room)
constexpr uint16_t kFloor = 1;
constexpr uint16_t kCeiling = 2;
constexpr uint16_t kWallX0 = 3;        ///< wall x = 0
constexpr uint16_t kWallX1 = 4;        ///< wall x = size_x
constexpr uint16_t kWallY0 = 5;        ///< wall y = 0
constexpr uint16_t kWallY1 = 6;        ///< wall y = size_y
constexpr uint16_t kFirstObject = 10;  ///< object i (config order) has id kFirstObject + i
}  // namespace label

/// Pinhole intrinsics of the (registered) RGB-D camera, optical frame x right, y down, z forward.
struct PinholeModel
{
    int width = 0, height = 0;
    double fx = 0, fy = 0, cx = 0, cy = 0;
};

/// Pose of an object's footprint centre on the floor plan.
struct ObjectPose
{
    double x = 0, y = 0;
    double base_z = 0;  ///< height of the object's bottom
    double yaw = 0;     ///< rad
    bool present = true;
};

/// An 8-bit BGR texture on a face, `texels_per_m` texels per metre in both directions.
struct Texture
{
    int width = 0, height = 0;
    float texels_per_m = 0;
    std::vector<uint8_t> bgr;
};

/// One rendered frame without sensor noise.
struct RenderBuffers
{
    PinholeModel camera;
    std::vector<float> depth;  ///< z in the optical frame (m), row-major
    std::vector<uint16_t> labels;
    std::vector<float> cos_incidence;  ///< |cos| of the angle between ray and surface normal
    std::vector<float> bgr;            ///< noiseless colour, 3 per pixel, 0..255
    void resize(const PinholeModel& cam, bool with_colour);
};

/// Result of one ray cast. `t` is the ray parameter: the hit is origin + t * dir.
struct SurfaceHit
{
    float t = 0;
    uint16_t label = label::kNone;
    int face = -1;       ///< index into the scene's face table
    float s = 0, u = 0;  ///< texture coordinates on the face, metres
    float cos_incidence = 0;
    Eigen::Vector3f normal_world = Eigen::Vector3f::Zero();
};

class RgbdScene
{
   public:
    RgbdScene(const RoomParams& room, const std::vector<ObjectParams>& objects);

    const RoomParams& room() const { return room_; }
    size_t numObjects() const { return objects_.size(); }
    const std::string& objectName(size_t i) const { return objects_.at(i).name; }
    static uint16_t objectLabel(size_t i) { return static_cast<uint16_t>(label::kFirstObject + i); }
    /// Extents of the object's bounding box in its own frame (x, y, z).
    Eigen::Vector3d objectSize(size_t i) const;
    const ObjectPose& objectPose(size_t i) const { return objects_.at(i).pose; }
    void setObjectPose(size_t i, const ObjectPose& p) { objects_.at(i).pose = p; }

    /// World corners of object i's bounding box at pose `p` (ignores `present`).
    std::vector<Eigen::Vector3d> objectCorners(size_t i, const ObjectPose& p) const;
    /// True if the 2D footprint of object i at pose `p`, grown by `margin`, contains (x, y).
    bool footprintContains(size_t i, const ObjectPose& p, double x, double y, double margin) const;

    /// Nearest hit of the ray origin + t * dir, t > 0, over room and present objects.
    bool castRay(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, SurfaceHit& hit) const;
    /// Shaded colour (BGR, 0..255) of a hit: texture times a view-independent Lambert term.
    Eigen::Vector3f shade(const SurfaceHit& hit) const;

    /// Distance from `p_world` to the surface labelled `id` (inf if absent). For tests.
    double distanceToSurface(const Eigen::Vector3d& p_world, uint16_t id) const;
    /// Noiseless colour of the surface `id` at the point nearest `p_world`. For tests.
    bool colourAt(const Eigen::Vector3d& p_world, uint16_t id, Eigen::Vector3f& bgr) const;

    /// Renders depth, labels and (unless labels_only) colour seen from T_world_cam (optical
    /// frame), splitting rows over `threads` threads. Depth is the optical z of the hit.
    void render(const PinholeModel& cam, const Eigen::Isometry3d& T_world_cam, RenderBuffers& out,
                int threads, bool labels_only) const;

    /// Extra copies of objects drawn with their own label (used to check event visibility).
    struct Ghost
    {
        size_t object;
        ObjectPose pose;
    };
    void setGhosts(std::vector<Ghost> ghosts) { ghosts_ = std::move(ghosts); }

   private:
    struct Part
    {
        Eigen::Vector3f lo, hi;  ///< in the object frame
        int first_face;          ///< faces first_face + (0..5) = -x, +x, -y, +y, -z, +z
    };
    struct Object
    {
        std::string name;
        uint16_t id;
        std::vector<Part> parts;
        Eigen::Vector3f bb_lo, bb_hi;
        ObjectPose pose;
    };
    struct Face
    {
        int texture;
    };
    struct Instance;  // per-frame placement of an object

    int addTexture(double w_m, double h_m, uint64_t seed, int style);
    void buildInstances(const Eigen::Vector3f& origin, std::vector<Instance>& out) const;
    bool castRayImpl(const Eigen::Vector3f& o, const Eigen::Vector3f& d,
                     const Instance* const* inst, size_t n_inst, SurfaceHit& hit) const;
    bool surfaceNear(const Eigen::Vector3d& p_world, uint16_t id, SurfaceHit& hit,
                     double& dist) const;
    Eigen::Vector3f sampleTexture(int face, float s, float u) const;

    RoomParams room_;
    std::vector<Object> objects_;
    std::vector<Face> faces_;  // 0..5: room floor, ceiling, x0, x1, y0, y1; then object faces
    std::vector<Texture> textures_;
    std::vector<Ghost> ghosts_;
};

/// The optical-frame pose of the camera for a robot at (x, y, theta) (camera mount from params).
/// Pose of the sensor's carrier at time t_s (s since the first frame) on the path pose
/// (x, y, theta): the robot base, or under [camera] path = handheld the hand-held device,
/// tilted and lifted (RgbdScenario.h).
Eigen::Isometry3d carrierPoseInWorld(const CameraParams& cam, double x, double y, double theta,
                                     double t_s);
/// The camera's optical frame (X right, Y down, Z forward) in the world at that time.
Eigen::Isometry3d cameraPoseInWorld(const CameraParams& cam, double x, double y, double theta,
                                    double t_s);
/// The mount as MRPT's sensorPose: the depth frame (+X forward, +Y left, +Z up) on the robot.
Eigen::Isometry3d depthFrameOnRobot(const CameraParams& cam);
/// Rotation from MRPT's depth frame to the optical frame: CPose3D(0,0,0,-90deg,0,-90deg).
Eigen::Isometry3d opticalInDepthFrame();
PinholeModel pinholeFrom(const CameraParams& cam);

}  // namespace dekf::sim
