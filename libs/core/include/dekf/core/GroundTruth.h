#pragma once
/// \file GroundTruth.h
/// Ground truth beside a rawlog: the robot path and the landmark positions over time.
///
/// dekf's files, named after the rawlog `NAME.rawlog`:
///  - `NAME.gt.tum`            robot path, TUM (timestamp tx ty tz qx qy qz qw), one line a step;
///  - `NAME.gt_landmarks.csv`  `id,t_from,x,y,z`: landmark `id` is at (x,y,z) from t_from on;
///  - `NAME.gt_moves.csv`      `time,id,from_x,from_y,from_z,to_x,to_y,to_z`: each move.
/// MRPT simul-landmarks' files `NAME.rawlog_ground_truth.txt` (landmarks) and
/// `NAME.rawlog_ground_truth_robot_path.txt` (x y z yaw pitch roll per step, 1 s apart) are read
/// as well.

#include <dekf/core/Trajectory.h>
#include <dekf/core/Types.h>

#include <map>
#include <optional>
#include <string>
#include <vector>

namespace dekf::core
{
struct LandmarkTruth
{
    LandmarkId id = kNoId;
    /// (t_from, position), sorted by time; the first entry holds from the start.
    std::vector<std::pair<double, Eigen::Vector3d>> segments;
    Eigen::Vector3d at(double t) const;
};

struct MoveTruth
{
    double t = 0;
    LandmarkId id = kNoId;
    Eigen::Vector3d from = Eigen::Vector3d::Zero(), to = Eigen::Vector3d::Zero();
};

struct GroundTruth
{
    Trajectory robot;
    std::map<LandmarkId, LandmarkTruth> landmarks;
    std::vector<MoveTruth> moves;
    std::string origin;  ///< which files it came from
    /// True when the robot path has no usable timestamps and is matched by step index
    /// (simul-landmarks stamps observations with the wall clock); robot[i].t = i then.
    bool indexed = false;

    /// Looks for ground truth beside `rawlog_path` (dekf's or simul-landmarks' naming).
    static std::optional<GroundTruth> loadBeside(const std::string& rawlog_path);
    /// Writes dekf's files beside `rawlog_path`.
    void writeBeside(const std::string& rawlog_path) const;
    /// The first move time of `id` after `t`, if any.
    std::optional<MoveTruth> moveOf(LandmarkId id) const;
};

/// `dir/stem.ext` -> `dir/stem` (for the names of files beside a rawlog).
std::string stripExtension(const std::string& path);

}  // namespace dekf::core
