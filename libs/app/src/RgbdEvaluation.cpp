#include <dekf/app/RgbdEvaluation.h>
#include <dekf/core/GroundTruth.h>
#include <dekf/core/Json.h>
#include <dekf/core/Trajectory.h>
#include <dekf/simulation/rgbd/RgbdScenario.h>
#include <mrpt/system/filesystem.h>

#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <set>
#include <sstream>
#include <stdexcept>

namespace dekf::app
{
namespace
{
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr size_t kNoFrame = static_cast<size_t>(-1);
/// Times in the ground-truth files and the rawlog agree to 1e-9 s; rows "at" a frame time are
/// compared with this tolerance.
constexpr double kRowTimeTolerance_s = 1e-6;
/// A true ray that ends this much nearer than a landmark's place hit an occluder (the same
/// tolerance as the surface test of the re-observable landmarks at a new place).
constexpr double kOccluderMargin_m = 0.03;

bool changes(const sim::GtMove& m)
{
    return m.action == "move" || m.action == "remove";
}

/// World pose of an object's frame (footprint centre at its base, yaw about z).
Eigen::Isometry3d objectFrame(double x, double y, double base_z, double yaw_deg)
{
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(x, y, base_z);
    T.linear() =
        Eigen::AngleAxisd(yaw_deg * M_PI / 180, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    return T;
}

Eigen::Isometry3d boxFrame(const sim::GtObjectBox& b)
{
    return objectFrame(b.x_m, b.y_m, b.base_z_m, b.yaw_deg);
}

sim::GtObjectBox boxAt(const sim::GtObjectBox& sized, const std::array<double, 4>& pose)
{
    sim::GtObjectBox b = sized;
    b.x_m = pose[0];
    b.y_m = pose[1];
    b.base_z_m = pose[2];
    b.yaw_deg = pose[3];
    b.present = true;
    return b;
}

}  // namespace

FrameAnchor firstPoseAnchor(const std::vector<StepRecord>& steps, const core::Trajectory& gt,
                            double max_dt)
{
    FrameAnchor a;
    for (const auto& s : steps)
    {
        const auto it =
            std::lower_bound(gt.begin(), gt.end(), s.t - max_dt,
                             [](const core::StampedPose& p, double t) { return p.t < t; });
        if (it == gt.end() || std::abs(it->t - s.t) > max_dt) continue;
        if (s.robot.full)
        {
            // A 6-DoF estimate: the whole first pose.
            a.R = it->q.normalized().toRotationMatrix() * s.robot.T.linear().transpose();
            a.t = it->p - a.R * s.robot.T.translation();
            a.yaw_rad = std::atan2(a.R(1, 0), a.R(0, 0));
            a.full = true;
            break;
        }
        a.yaw_rad = it->yaw() - s.robot.x[2];
        a.R = Eigen::AngleAxisd(a.yaw_rad, Eigen::Vector3d::UnitZ()).toRotationMatrix();
        a.t = it->p - a.R * Eigen::Vector3d(s.robot.x[0], s.robot.x[1], 0);
        a.t.z() = 0;
        break;
    }
    return a;
}

std::vector<StepRecord> anchoredSteps(const std::vector<StepRecord>& steps, const FrameAnchor& a)
{
    std::vector<StepRecord> out = steps;
    Eigen::Matrix3d J = Eigen::Matrix3d::Identity();
    J.topLeftCorner<2, 2>() = a.R.topLeftCorner<2, 2>();
    for (auto& s : out)
    {
        if (s.robot.full)
        {
            // T <- A T; the translation error turns with A, the rotation error (body) does not.
            s.robot.T.linear() = a.R * s.robot.T.linear();
            s.robot.T.translation() = a(s.robot.T.translation());
            const Eigen::Matrix3d& R = s.robot.T.linear();
            s.robot.x = Eigen::Vector3d(s.robot.T.translation().x(), s.robot.T.translation().y(),
                                        std::atan2(R(1, 0), R(0, 0)));
            Eigen::Matrix<double, 6, 6> B = Eigen::Matrix<double, 6, 6>::Identity();
            B.topLeftCorner<3, 3>() = a.R;
            s.robot.P6 = B * s.robot.P6 * B.transpose();
            s.robot.P.topLeftCorner<2, 2>() = a.R.topLeftCorner<2, 2>() *
                                              s.robot.P.topLeftCorner<2, 2>() *
                                              a.R.topLeftCorner<2, 2>().transpose();
            s.robot.P.block<2, 1>(0, 2) = a.R.topLeftCorner<2, 2>() * s.robot.P.block<2, 1>(0, 2);
            s.robot.P.block<1, 2>(2, 0) = s.robot.P.block<2, 1>(0, 2).transpose();
            continue;
        }
        const Eigen::Vector3d p = a(Eigen::Vector3d(s.robot.x[0], s.robot.x[1], 0));
        s.robot.x = Eigen::Vector3d(p.x(), p.y(), s.robot.x[2] + a.yaw_rad);
        s.robot.P = J * s.robot.P * J.transpose();
    }
    return out;
}

double LandmarkTruthTrack::spread() const
{
    if (n_on_label < 2) return 0.0;
    const double n = static_cast<double>(n_on_label);
    return std::sqrt(std::max(0.0, sum_sq_local / n - (sum_local / n).squaredNorm()));
}

void ConsistencyBin::add(double nees, double error_sq, double sigma_sq)
{
    ++samples;
    if (nees > limit_99) ++over_99;
    nees_sum += nees;
    error_sq_sum += error_sq;
    sigma_sq_sum += sigma_sq;
}

double ConsistencyBin::neesMean() const
{
    return samples ? nees_sum / static_cast<double>(samples) : kNaN;
}

double ConsistencyBin::overShare() const
{
    return samples ? static_cast<double>(over_99) / static_cast<double>(samples) : kNaN;
}

double ConsistencyBin::errorRms() const
{
    return samples ? std::sqrt(error_sq_sum / static_cast<double>(samples)) : kNaN;
}

double ConsistencyBin::sigmaRms() const
{
    return samples ? std::sqrt(sigma_sq_sum / static_cast<double>(samples)) : kNaN;
}

ConsistencyBin wholeRange(int dof)
{
    ConsistencyBin b;
    b.to_m = std::numeric_limits<double>::infinity();
    b.limit_99 = core::chi2Quantile(0.99, dof);
    return b;
}

std::vector<ConsistencyBin> distanceBins(int dof)
{
    const double inf = std::numeric_limits<double>::infinity();
    std::vector<ConsistencyBin> bins(4);
    const double edges[] = {0, 1.5, 2.5, 3.5, inf};
    const double limit = core::chi2Quantile(0.99, dof);
    for (size_t k = 0; k < bins.size(); ++k)
    {
        bins[k].from_m = edges[k];
        bins[k].to_m = edges[k + 1];
        bins[k].limit_99 = limit;
    }
    return bins;
}

namespace
{
ConsistencyBin* binOf(std::vector<ConsistencyBin>& bins, double distance_m)
{
    for (auto& b : bins)
        if (distance_m >= b.from_m && distance_m < b.to_m) return &b;
    return nullptr;
}
}  // namespace

double ContaminationCount::fraction() const
{
    return points ? static_cast<double>(inside) / static_cast<double>(points) : kNaN;
}

ContaminationCount countContamination(const std::vector<Eigen::Vector3f>& points,
                                      const std::vector<ChangedVolume>& volumes, double margin_m,
                                      double floor_band_m)
{
    ContaminationCount c;
    c.points = points.size();
    c.per_volume.assign(volumes.size(), 0);
    for (const auto& pf : points)
    {
        const Eigen::Vector3d p = pf.cast<double>();
        for (size_t k = 0; k < volumes.size(); ++k)
        {
            const auto& v = volumes[k];
            if (p.z() < v.box.base_z_m + floor_band_m) continue;
            if (!v.box.contains(p, margin_m)) continue;
            if (v.refine && !v.refine(p)) continue;
            ++c.inside;
            ++c.per_volume[k];
            break;
        }
    }
    return c;
}

RgbdDetection evaluateRgbdDetections(
    const std::map<core::LandmarkId, LandmarkTruthTrack>& tracks,
    const std::vector<sim::GtMove>& moves, const std::vector<MoveVisibility>& visibility,
    const std::vector<core::StateEvent>& events, const std::vector<size_t>& step_frame,
    int min_visible_frames,
    const std::function<bool(core::LandmarkId, size_t)>& ingoing_at_new_place, int min_reobservable,
    const std::map<uint16_t, size_t>& reobserved_untracked)
{
    if (visibility.size() != moves.size())
        throw std::invalid_argument("evaluateRgbdDetections: one visibility per move expected");
    RgbdDetection d;
    // End of each change's window: the object's next change (any action), else forever.
    std::vector<size_t> window_end(moves.size(), kNoFrame);
    for (size_t j = 0; j < moves.size(); ++j)
        for (size_t k = 0; k < moves.size(); ++k)
            if (moves[k].object_id == moves[j].object_id && moves[k].frame > moves[j].frame)
                window_end[j] = std::min(window_end[j], moves[k].frame);

    std::vector<bool> found_out(moves.size(), false), found_in(moves.size(), false);
    std::set<core::LandmarkId> lm_out, lm_in;
    // Per object: the landmarks with a correct event in each change's window, and the landmarks
    // with a wrong event, per kind.
    std::vector<std::set<core::LandmarkId>> win_out(moves.size()), win_in(moves.size());
    std::set<core::LandmarkId> wrong_out, wrong_in;
    for (const auto& e : events)
    {
        const bool out = e.to == core::LandmarkState::Outgoing;
        const bool in = e.to == core::LandmarkState::Ingoing;
        if (!out && !in) continue;
        auto& c = out ? d.outgoing : d.ingoing;
        const size_t f = e.step < step_frame.size() ? step_frame[e.step] : kNoFrame;
        const auto it = tracks.find(e.id);
        bool ok = false;
        if (f != kNoFrame && it != tracks.end())
            for (size_t j = 0; j < moves.size(); ++j)
            {
                const auto& m = moves[j];
                if (m.object_id != it->second.label || m.frame > f) continue;
                if (out ? !changes(m) : m.action != "move") continue;
                if (it->second.first_frame >= m.frame) continue;
                if (in && ingoing_at_new_place && !ingoing_at_new_place(e.id, j)) continue;
                ok = true;
                if (f < window_end[j])
                {
                    (out ? found_out : found_in)[j] = true;
                    (out ? win_out : win_in)[j].insert(e.id);
                }
            }
        (ok ? c.correct : c.wrong)++;
        if (ok) (out ? lm_out : lm_in).insert(e.id);
        if (!ok) (out ? wrong_out : wrong_in).insert(e.id);
    }

    std::set<core::LandmarkId> moved;
    for (size_t j = 0; j < moves.size(); ++j)
    {
        const auto& m = moves[j];
        if (!changes(m)) continue;
        size_t before = 0;
        for (const auto& [id, t] : tracks)
            if (t.label == m.object_id && t.first_frame < m.frame)
            {
                ++before;
                moved.insert(id);
            }
        if (before == 0) continue;  // nothing of it was mapped: nothing to detect
        ++d.moved_objects;
        if (visibility[j].old_place_frames >= static_cast<size_t>(min_visible_frames))
        {
            ++d.outgoing.expected;
            if (found_out[j]) ++d.outgoing.found;
        }
        if (m.action == "move" &&
            visibility[j].new_place_frames >= static_cast<size_t>(min_visible_frames) &&
            visibility[j].reobservable_landmarks < static_cast<size_t>(min_reobservable))
            ++d.ingoing_not_reobservable;
        else if (m.action == "move" &&
                 visibility[j].new_place_frames >= static_cast<size_t>(min_visible_frames))
        {
            ++d.ingoing.expected;
            if (found_in[j]) ++d.ingoing.found;
        }
    }
    d.moved_landmarks = moved.size();
    for (auto id : moved)
    {
        d.moved_landmarks_outgoing += lm_out.count(id);
        d.moved_landmarks_ingoing += lm_in.count(id);
    }

    // Per object. "Most" is strictly more than half.
    const auto most = [](size_t n, size_t of) { return of > 0 && 2 * n > of; };
    const size_t min_eligible = static_cast<size_t>(std::max(1, min_reobservable));
    d.changes.resize(moves.size());
    for (size_t j = 0; j < moves.size(); ++j)
        for (const bool out : {true, false})
        {
            const auto& m = moves[j];
            if (out ? !changes(m) : m.action != "move") continue;
            const auto& eligible =
                out ? visibility[j].old_place_landmarks : visibility[j].new_place_landmarks;
            const auto& hit = (out ? win_out : win_in)[j];
            size_t n = 0;
            for (auto id : eligible) n += hit.count(id);
            (out ? d.changes[j].outgoing_eligible : d.changes[j].ingoing_eligible) =
                eligible.size();
            (out ? d.changes[j].outgoing_with_event : d.changes[j].ingoing_with_event) = n;
            auto& c = out ? d.outgoing_objects : d.ingoing_objects;
            const bool declared = most(n, eligible.size());
            if (declared) ++c.declared;
            if (eligible.size() >= min_eligible)
            {
                ++c.expected;
                if (declared) ++c.found;
            }
        }
    // Surfaces declared by wrong events: re-observed landmarks per label, and those of them with
    // a wrong event of each kind.
    std::map<uint16_t, size_t> reobserved = reobserved_untracked, bad_out, bad_in;
    for (const auto& [id, t] : tracks)
    {
        if (t.n_total < 2) continue;
        ++reobserved[t.label];
        bad_out[t.label] += wrong_out.count(id);
        bad_in[t.label] += wrong_in.count(id);
    }
    std::set<uint16_t> changing;
    for (const auto& m : moves)
        if (changes(m)) changing.insert(m.object_id);
    std::set<uint16_t> false_dynamic;
    for (const auto& [label, n] : reobserved)
    {
        if (label == sim::label::kNone) continue;
        for (const bool out : {true, false})
        {
            const auto& bad = out ? bad_out : bad_in;
            const auto it = bad.find(label);
            if (it == bad.end() || !most(it->second, n)) continue;
            auto& c = out ? d.outgoing_objects : d.ingoing_objects;
            ++c.declared;
            ++c.declared_wrong;
            if (!changing.count(label)) false_dynamic.insert(label);
        }
    }
    d.false_dynamic_objects = false_dynamic.size();
    return d;
}

bool RgbdEvaluator::present(const std::string& rawlog_path)
{
    return mrpt::system::fileExists(core::stripExtension(rawlog_path) + ".gt_objects.csv");
}

RgbdEvaluator::RgbdEvaluator(const std::string& rawlog_path, const EvaluationParams& p)
    : rawlog_(rawlog_path), p_(p)
{
    dir_ = mrpt::system::extractFileDirectory(rawlog_path);
    if (dir_.empty()) dir_ = "./";
    gt_ = sim::RgbdGroundTruth::load(rawlog_path);
    const std::string scene_ini = core::stripExtension(rawlog_path) + ".gt_scene.ini";
    if (mrpt::system::fileExists(scene_ini))
    {
        auto cfg = core::Config::fromFile(scene_ini);
        // Geometry does not depend on the texture resolution: the coarsest builds fastest.
        cfg.set("room", "texels_per_m", "20");
        const auto sc = sim::RgbdScenario::load(cfg);
        scene_ = std::make_unique<sim::RgbdScene>(sc.room, sc.objects);
        scene_camera_ = sc.camera;
        cam_ = sim::pinholeFrom(sc.camera);
        have_cam_ = true;
    }
    uint16_t max_id = 0;
    for (const auto& b : gt_.objects) max_id = std::max(max_id, b.object_id);
    object_changes_.assign(max_id + 1u, false);
    alive_at_change_.resize(gt_.moves.size());
    for (const auto& m : gt_.moves)
        if (changes(m) && m.object_id < object_changes_.size()) object_changes_[m.object_id] = true;
}

RgbdEvaluator::~RgbdEvaluator() = default;

long RgbdEvaluator::frameOf(double t) const
{
    const auto& fr = gt_.frames;
    const auto it = std::lower_bound(fr.begin(), fr.end(), t - p_.max_time_difference_s,
                                     [](const sim::GtFrame& f, double x) { return f.time_s < x; });
    if (it == fr.end() || std::abs(it->time_s - t) > p_.max_time_difference_s) return -1;
    return static_cast<long>(it - fr.begin());
}

void RgbdEvaluator::setSceneAt(double t)
{
    if (!scene_) return;
    size_t version = 0;
    for (const auto& b : gt_.objects) version += b.time_s <= t + kRowTimeTolerance_s ? 1 : 0;
    if (version == scene_version_) return;
    scene_version_ = version;
    for (const auto& b : gt_.objectsAt(t + kRowTimeTolerance_s))
    {
        if (b.object_id < sim::label::kFirstObject) continue;
        const size_t i = b.object_id - sim::label::kFirstObject;
        if (i >= scene_->numObjects()) continue;
        sim::ObjectPose op;
        op.x = b.x_m;
        op.y = b.y_m;
        op.base_z = b.base_z_m;
        op.yaw = b.yaw_deg * M_PI / 180;
        op.present = b.present;
        scene_->setObjectPose(i, op);
    }
}

const std::vector<uint16_t>* RgbdEvaluator::labelImage(size_t frame, int& w, int& h)
{
    if (static_cast<long>(frame) != label_frame_)
    {
        const auto& f = gt_.frames.at(frame);
        if (f.labels_png.empty()) return nullptr;
        const std::string path = dir_ + "/" + f.labels_png;
        const cv::Mat m = cv::imread(path, cv::IMREAD_UNCHANGED);
        if (m.empty()) return nullptr;
        if (m.type() != CV_16UC1)
            throw std::runtime_error("label image '" + path +
                                     "' is not a 16-bit single-channel PNG");
        label_frame_ = static_cast<long>(frame);
        label_w_ = m.cols;
        label_h_ = m.rows;
        label_buf_.assign(m.begin<uint16_t>(), m.end<uint16_t>());
    }
    w = label_w_;
    h = label_h_;
    return &label_buf_;
}

uint16_t RgbdEvaluator::labelFromImage(size_t frame, double u, double v)
{
    int w = 0, h = 0;
    const auto* lab = labelImage(frame, w, h);
    if (!lab) return sim::label::kNone;
    const int iu = static_cast<int>(std::lround(u)), iv = static_cast<int>(std::lround(v));
    if (iu < 0 || iv < 0 || iu >= w || iv >= h) return sim::label::kNone;
    return (*lab)[static_cast<size_t>(iv) * static_cast<size_t>(w) + static_cast<size_t>(iu)];
}

void RgbdEvaluator::observe(const core::Step& step, const std::vector<core::LandmarkId>& assoc)
{
    step_truth_.clear();
    step_truth_index_ = step.index;
    const double t = core::toSeconds(step.stamp);
    const long fl = frameOf(t);
    if (step_frame_.size() <= step.index) step_frame_.resize(step.index + 1, kNoFrame);
    if (fl < 0) return;
    const auto frame = static_cast<size_t>(fl);
    step_frame_[step.index] = frame;
    if (assoc.empty() || frame >= gt_.camera.size()) return;
    sim::PinholeModel cam = cam_;
    if (step.rgbd)
    {
        cam.width = step.rgbd->width;
        cam.height = step.rgbd->height;
        cam.fx = step.rgbd->fx;
        cam.fy = step.rgbd->fy;
        cam.cx = step.rgbd->cx;
        cam.cy = step.rgbd->cy;
        if (!have_cam_) cam_ = cam, have_cam_ = true;
    }
    const auto& cp = gt_.camera[frame];
    const Eigen::Matrix3d R = cp.q.toRotationMatrix();
    setSceneAt(t);
    for (size_t i = 0; i < step.observations.size() && i < assoc.size(); ++i)
    {
        const auto id = assoc[i];
        const auto& o = step.observations[i];
        if (id == core::kNoId || !std::isfinite(o.u_px) || !std::isfinite(o.v_px)) continue;
        auto it = tracks_.find(id);
        const bool first = it == tracks_.end();
        uint16_t hit_label = sim::label::kNone;
        Eigen::Vector3d p_true = Eigen::Vector3d::Zero();
        bool have_point = false;
        if (scene_ && cam.fx > 0 && cam.fy > 0)
        {
            // The true camera ray through the keypoint (pixel centres at integer coordinates,
            // as the simulator renders), cast into the scene as it is at this frame.
            const Eigen::Vector3d d_cam((o.u_px - cam.cx) / cam.fx, (o.v_px - cam.cy) / cam.fy, 1);
            sim::SurfaceHit hit;
            if (scene_->castRay(cp.p, R * d_cam, hit))
            {
                hit_label = hit.label;
                p_true = cp.p + static_cast<double>(hit.t) * (R * d_cam);
                have_point = true;
                // Point3D observations are in the camera's optical frame, on this same ray:
                // their error against the truth is the depth's (along the optical axis).
                if (o.z.size() == 3 && o.R.rows() == 3 && o.R(2, 2) > 0)
                {
                    const double e = o.z.z() - static_cast<double>(hit.t);
                    if (auto* b = binOf(obs_depth_, static_cast<double>(hit.t)))
                        b->add(e * e / o.R(2, 2), e * e, o.R(2, 2));
                }
            }
        }
        else if (first)
            hit_label = labelFromImage(frame, o.u_px, o.v_px);
        if (first)
        {
            LandmarkTruthTrack tr;
            tr.label = hit_label;
            tr.first_frame = frame;
            it = tracks_.emplace(id, tr).first;
        }
        auto& tr = it->second;
        ++tr.n_total;
        ++obs_total_;
        if (!have_point) continue;
        step_truth_[id] = {p_true, hit_label};
        if (hit_label != tr.label)
        {
            ++obs_off_label_;
            continue;
        }
        Eigen::Vector3d local = p_true;
        if (tr.label >= sim::label::kFirstObject)
        {
            const size_t oi = tr.label - sim::label::kFirstObject;
            const auto& op = scene_->objectPose(oi);
            local = objectFrame(op.x, op.y, op.base_z, op.yaw * 180 / M_PI).inverse() * p_true;
        }
        Eigen::Vector3d view = (cp.p - p_true).normalized();
        if (tr.label >= sim::label::kFirstObject)
        {
            const size_t oi = tr.label - sim::label::kFirstObject;
            const auto& op = scene_->objectPose(oi);
            view =
                objectFrame(op.x, op.y, op.base_z, op.yaw * 180 / M_PI).linear().transpose() * view;
        }
        tr.sum_local += local;
        tr.sum_sq_local += local.squaredNorm();
        tr.sum_view_local += view;
        tr.sum_distance_m += (cp.p - p_true).norm();
        ++tr.n_on_label;
    }
}

void RgbdEvaluator::observeDynamic(const core::Step& step,
                                   const std::vector<core::LandmarkEstimate>& landmarks)
{
    for (const auto& l : landmarks)
    {
        if (l.cls != core::LandmarkClass::Dynamic || !l.located || l.last_seen_step != step.index)
            continue;
        // Updated at this step: one more observation accepted by its gate. (An ingoing
        // landmark keeps the association of an observation its gate rejected, as evidence.)
        auto& acc = dynamic_accepted_[l.id];
        const bool updated = l.accepted > acc;
        acc = l.accepted;
        if (!updated) continue;
        if (dynamic_samples_.size() >= kMaxDynamicSamples) return;
        // Judged against the true point of the observation it was updated with: where the
        // individual filter should be, whichever surface point it follows (a landmark declared
        // moved wrongly may have been matched to another point of a similar texture).
        const auto it = step_truth_.find(l.id);
        if (step_truth_index_ != step.index || it == step_truth_.end()) continue;
        const uint16_t label = it->second.second;
        const bool changed = label >= sim::label::kFirstObject && label < object_changes_.size() &&
                             object_changes_[label];
        dynamic_samples_.push_back({l.id, changed, it->second.first, l.p_world, l.cov});
    }
}

bool RgbdEvaluator::wantsAlive(const core::Step& step) const
{
    const long f = frameOf(core::toSeconds(step.stamp));
    if (f < 0) return false;
    for (size_t j = 0; j < gt_.moves.size(); ++j)
        if (!alive_at_change_[j] && gt_.moves[j].frame <= static_cast<size_t>(f)) return true;
    return false;
}

void RgbdEvaluator::noteAlive(const core::Step& step,
                              const std::vector<core::LandmarkEstimate>& alive)
{
    const long f = frameOf(core::toSeconds(step.stamp));
    if (f < 0) return;
    std::set<core::LandmarkId> ids;
    for (const auto& l : alive) ids.insert(l.id);
    for (size_t j = 0; j < gt_.moves.size(); ++j)
        if (!alive_at_change_[j] && gt_.moves[j].frame <= static_cast<size_t>(f))
            alive_at_change_[j] = ids;
}

void RgbdEvaluator::retain(const std::vector<core::LandmarkEstimate>& alive,
                           const std::vector<core::StateEvent>& events)
{
    std::set<core::LandmarkId> ids;
    for (const auto& l : alive) ids.insert(l.id);
    for (const auto& e : events)
        if (e.to == core::LandmarkState::Ingoing || e.to == core::LandmarkState::Outgoing)
            ids.insert(e.id);
    for (auto it = tracks_.begin(); it != tracks_.end();)
    {
        const uint16_t lab = it->second.label;
        const bool changing = lab < object_changes_.size() && object_changes_[lab];
        if (!changing && !ids.count(it->first))
        {
            if (it->second.n_total >= 2) ++reobserved_dropped_[lab];
            it = tracks_.erase(it);
        }
        else
            ++it;
    }
}

bool RgbdEvaluator::inImage(const Eigen::Vector3d& pw, size_t frame) const
{
    const auto& cp = gt_.camera[frame];
    const Eigen::Vector3d pc = cp.q.toRotationMatrix().transpose() * (pw - cp.p);
    if (pc.z() < p_.rgbd_min_view_depth_m || pc.z() > p_.rgbd_max_view_depth_m) return false;
    const double u = cam_.fx * pc.x() / pc.z() + cam_.cx;
    const double v = cam_.fy * pc.y() / pc.z() + cam_.cy;
    const double mg = p_.rgbd_view_margin_px;
    return u >= mg && v >= mg && u <= cam_.width - 1 - mg && v <= cam_.height - 1 - mg;
}

bool RgbdEvaluator::reidentifiable(const Eigen::Vector3d& pw, const Eigen::Vector3d& vw,
                                   double cos_max, size_t frame) const
{
    return inImage(pw, frame) && (gt_.camera[frame].p - pw).normalized().dot(vw) >= cos_max;
}

std::vector<MoveVisibility> RgbdEvaluator::visibility(size_t last_frame)
{
    const auto& moves = gt_.moves;
    std::vector<MoveVisibility> vis(moves.size());
    if (!have_cam_ || gt_.frames.empty()) return vis;
    const size_t N = static_cast<size_t>(std::max(1, p_.rgbd_min_visible_frames));
    last_frame = std::min(last_frame, gt_.frames.size() - 1);
    std::map<uint16_t, sim::GtObjectBox> sized;
    for (const auto& b : gt_.objects) sized.emplace(b.object_id, b);

    // Outgoing: the old box centre projected into the true camera (no occlusion test).
    for (size_t j = 0; j < moves.size(); ++j)
    {
        const auto& m = moves[j];
        if (!changes(m) || !sized.count(m.object_id) || !std::isfinite(m.from[0])) continue;
        const auto box = boxAt(sized.at(m.object_id), m.from);
        const Eigen::Vector3d c(box.x_m, box.y_m, box.base_z_m + box.size_z_m / 2);
        for (size_t f = m.frame; f <= last_frame && f < gt_.camera.size(); ++f)
            if (inImage(c, f)) ++vis[j].old_place_frames;
    }

    // Ingoing: the object's label on enough of the label image after the move (the label PNGs,
    // else a quarter-resolution label render of the scene).
    size_t first = kNoFrame;
    for (const auto& m : moves)
        if (m.action == "move") first = std::min(first, m.frame);
    std::vector<uint16_t> lab;
    sim::RenderBuffers buf;
    for (size_t f = first; first != kNoFrame && f <= last_frame; ++f)
    {
        bool pending = false;
        for (size_t j = 0; j < moves.size(); ++j)
            pending = pending || (moves[j].action == "move" && moves[j].frame <= f &&
                                  vis[j].new_place_frames < N);
        if (!pending) continue;
        int w = 0, h = 0;
        const std::vector<uint16_t>* png = labelImage(f, w, h);
        if (png)
            lab = *png;
        else
        {
            if (!scene_ || f >= gt_.camera.size()) continue;
            setSceneAt(gt_.frames[f].time_s);
            sim::PinholeModel q = cam_;
            q.width = std::max(1, cam_.width / 4);
            q.height = std::max(1, cam_.height / 4);
            q.fx /= 4;
            q.fy /= 4;
            q.cx = (cam_.cx + 0.5) / 4 - 0.5;
            q.cy = (cam_.cy + 0.5) / 4 - 0.5;
            Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
            T.translation() = gt_.camera[f].p;
            T.linear() = gt_.camera[f].q.toRotationMatrix();
            scene_->render(q, T, buf, 1, true);
            lab = buf.labels;
            w = q.width;
            h = q.height;
        }
        if (lab.empty()) continue;
        for (size_t j = 0; j < moves.size(); ++j)
        {
            const auto& m = moves[j];
            if (m.action != "move" || m.frame > f || vis[j].new_place_frames >= N) continue;
            const auto n = static_cast<size_t>(std::count(lab.begin(), lab.end(), m.object_id));
            if (static_cast<double>(n) >= p_.rgbd_min_label_share * static_cast<double>(lab.size()))
                ++vis[j].new_place_frames;
        }
    }

    // Ingoing, by landmark: each landmark of a moved object, carried to the new place, must be
    // in view, unoccluded (the true ray hits it) and seen within the re-identification angle of
    // the directions it was mapped from, in N frames.
    if (scene_)
    {
        const double cos_max = std::cos(p_.rgbd_reidentify_angle_deg * M_PI / 180);
        for (size_t j = 0; j < moves.size(); ++j)
        {
            const auto& m = moves[j];
            if (m.action != "move") continue;
            size_t end = last_frame;
            for (const auto& k : moves)
                if (k.object_id == m.object_id && k.frame > m.frame)
                    end = std::min(end, k.frame - 1);
            const Eigen::Isometry3d T_new = objectFrame(m.to[0], m.to[1], m.to[2], m.to[3]);
            for (const auto& [id, tr] : tracks_)
            {
                if (tr.label != m.object_id || tr.first_frame >= m.frame || tr.n_on_label == 0)
                    continue;
                const Eigen::Vector3d pw = T_new * (tr.sum_local / double(tr.n_on_label));
                const Eigen::Vector3d vw = T_new.linear() * tr.sum_view_local.normalized();
                size_t seen = 0;
                for (size_t f = m.frame; f <= end && f < gt_.camera.size() && seen < N; ++f)
                {
                    if (!reidentifiable(pw, vw, cos_max, f)) continue;
                    const auto& cp = gt_.camera[f];
                    const Eigen::Vector3d to_cam = cp.p - pw;
                    setSceneAt(gt_.frames[f].time_s);
                    sim::SurfaceHit hit;
                    const Eigen::Vector3d dir = -to_cam.normalized();
                    if (!scene_->castRay(cp.p, dir, hit) || hit.label != m.object_id ||
                        std::abs(static_cast<double>(hit.t) - to_cam.norm()) > kOccluderMargin_m)
                        continue;
                    ++seen;
                }
                if (seen >= N)
                {
                    ++vis[j].reobservable_landmarks;
                    if (!alive_at_change_[j] || alive_at_change_[j]->count(id))
                        vis[j].new_place_landmarks.push_back(id);
                }
            }
        }

        // Outgoing, by landmark: each landmark of a changed object at its old true place must
        // be in view, seen within the re-identification angle and not hidden behind something
        // nearer (the object is gone from there), in N frames before the object's next change.
        for (size_t j = 0; j < moves.size(); ++j)
        {
            const auto& m = moves[j];
            if (!changes(m) || !std::isfinite(m.from[0])) continue;
            size_t end = last_frame;
            for (const auto& k : moves)
                if (k.object_id == m.object_id && k.frame > m.frame)
                    end = std::min(end, k.frame - 1);
            const Eigen::Isometry3d T_old = objectFrame(m.from[0], m.from[1], m.from[2], m.from[3]);
            for (const auto& [id, tr] : tracks_)
            {
                if (tr.label != m.object_id || tr.first_frame >= m.frame || tr.n_on_label == 0)
                    continue;
                if (alive_at_change_[j] && !alive_at_change_[j]->count(id)) continue;
                const Eigen::Vector3d pw = T_old * (tr.sum_local / double(tr.n_on_label));
                const Eigen::Vector3d vw = T_old.linear() * tr.sum_view_local.normalized();
                size_t seen = 0;
                for (size_t f = m.frame; f <= end && f < gt_.camera.size() && seen < N; ++f)
                {
                    if (!reidentifiable(pw, vw, cos_max, f)) continue;
                    const auto& cp = gt_.camera[f];
                    const Eigen::Vector3d to_cam = cp.p - pw;
                    setSceneAt(gt_.frames[f].time_s);
                    sim::SurfaceHit hit;
                    if (scene_->castRay(cp.p, -to_cam.normalized(), hit) &&
                        static_cast<double>(hit.t) < to_cam.norm() - kOccluderMargin_m)
                        continue;
                    ++seen;
                }
                if (seen >= N) vis[j].old_place_landmarks.push_back(id);
            }
        }
    }
    return vis;
}

RgbdEvaluation RgbdEvaluator::finish(const std::vector<StepRecord>& steps,
                                     const std::vector<core::LandmarkEstimate>& landmarks,
                                     const std::vector<core::StateEvent>& events,
                                     const core::MapPoints& map)
{
    RgbdEvaluation ev;
    ev.has_scene = scene_ != nullptr;
    ev.landmark_nees = wholeRange(3);
    ev.landmark_nees_by_distance = distanceBins(3);
    ev.observation_depth_by_distance = obs_depth_;
    const FrameAnchor anchor = firstPoseAnchor(steps, gt_.robot, p_.max_time_difference_s);
    ev.anchor_offset_m = anchor.t.norm();

    // Landmark truth at the end: mean true point on its surface, carried by its object.
    const double t_end = steps.empty() ? 0.0 : steps.back().t;
    std::map<uint16_t, sim::GtObjectBox> final_box;
    for (const auto& b : gt_.objectsAt(t_end + kRowTimeTolerance_s)) final_box[b.object_id] = b;
    if (scene_)
    {
        std::vector<double> err, err_unmoved, spread;
        for (const auto& l : landmarks)
        {
            if (l.cls != core::LandmarkClass::Static || !l.located) continue;
            const auto it = tracks_.find(l.id);
            if (it == tracks_.end()) continue;
            const auto& tr = it->second;
            if (tr.n_on_label < static_cast<size_t>(p_.rgbd_landmark_min_observations))
            {
                ++ev.landmarks_few_observations;
                continue;
            }
            Eigen::Vector3d truth = tr.sum_local / static_cast<double>(tr.n_on_label);
            bool unmoved = true;
            if (tr.label >= sim::label::kFirstObject)
            {
                const auto b = final_box.find(tr.label);
                if (b == final_box.end() || !b->second.present)
                {
                    ++ev.landmarks_on_removed;
                    continue;
                }
                truth = boxFrame(b->second) * truth;
                unmoved = !(tr.label < object_changes_.size() && object_changes_[tr.label]);
            }
            const Eigen::Vector3d ev3 = anchor(l.p_world) - truth;
            const double e = ev3.norm();
            err.push_back(e);
            // Its covariance in the world: the anchor's rotation (the anchored first pose has
            // no uncertainty, so the estimate's frame is the world's up to that rotation).
            const Eigen::Matrix3d C = anchor.R * l.cov * anchor.R.transpose();
            const auto nees = unmoved ? pointNees(ev3, C) : std::nullopt;
            if (nees)
            {
                ev.landmark_nees.add(*nees, e * e, C.trace());
                const double dist = tr.sum_distance_m / static_cast<double>(tr.n_on_label);
                if (auto* b = binOf(ev.landmark_nees_by_distance, dist))
                    b->add(*nees, e * e, C.trace());
            }
            spread.push_back(tr.spread());
            if (spread.back() > 0.05) ++ev.landmarks_spread_over_5cm;
            if (unmoved) err_unmoved.push_back(e);
        }
        ev.landmarks_evaluated = err.size();
        if (!err.empty())
        {
            double s = 0;
            for (double e : err) s += e;
            ev.landmark_error_mean_m = s / static_cast<double>(err.size());
            auto mid = err.begin() + static_cast<long>(err.size() / 2);
            std::nth_element(err.begin(), mid, err.end());
            ev.landmark_error_median_m = *mid;
            auto smid = spread.begin() + static_cast<long>(spread.size() / 2);
            std::nth_element(spread.begin(), smid, spread.end());
            ev.truth_spread_median_m = *smid;
        }
        if (!err_unmoved.empty())
        {
            double s = 0;
            for (double e : err_unmoved) s += e;
            ev.landmark_error_unmoved_mean_m = s / static_cast<double>(err_unmoved.size());
        }
        if (obs_total_)
            ev.observations_off_label_share =
                static_cast<double>(obs_off_label_) / static_cast<double>(obs_total_);
    }

    // Dynamic landmarks after each of their updates, against their observation's true point.
    ev.dynamic_nees = ev.dynamic_nees_on_changed = wholeRange(3);
    {
        std::set<core::LandmarkId> seen;
        std::vector<double> all;
        for (const auto& d : dynamic_samples_)
        {
            const Eigen::Vector3d e = anchor(d.p) - d.truth;
            const Eigen::Matrix3d C = anchor.R * d.cov * anchor.R.transpose();
            const auto nees = pointNees(e, C);
            if (!nees) continue;
            ev.dynamic_nees.add(*nees, e.squaredNorm(), C.trace());
            all.push_back(*nees);
            if (d.on_changed_object)
                ev.dynamic_nees_on_changed.add(*nees, e.squaredNorm(), C.trace());
            seen.insert(d.id);
        }
        ev.dynamic_landmarks = seen.size();
        if (!all.empty())
        {
            auto mid = all.begin() + static_cast<long>(all.size() / 2);
            std::nth_element(all.begin(), mid, all.end());
            ev.dynamic_nees_median = *mid;
        }
    }

    // Change detection.
    size_t last_frame = 0;
    for (size_t f : step_frame_)
        if (f != kNoFrame) last_frame = std::max(last_frame, f);
    const auto vis = visibility(last_frame);
    // An ingoing landmark must end near its object's new place (final estimate, anchored).
    std::map<core::LandmarkId, Eigen::Vector3d> final_place;
    for (const auto& l : landmarks)
        if (l.located) final_place[l.id] = anchor(l.p_world);
    std::map<uint16_t, sim::GtObjectBox> dims;
    for (const auto& b : gt_.objects) dims.emplace(b.object_id, b);
    const auto at_new_place = [&](core::LandmarkId id, size_t j)
    {
        const auto it = final_place.find(id);
        const auto& m = gt_.moves.at(j);
        if (it == final_place.end() || !dims.count(m.object_id) || !std::isfinite(m.to[0]))
            return false;
        return boxAt(dims.at(m.object_id), m.to).contains(it->second, p_.ingoing_place_margin_m);
    };
    ev.detection = evaluateRgbdDetections(tracks_, gt_.moves, vis, events, step_frame_,
                                          p_.rgbd_min_visible_frames, at_new_place,
                                          p_.rgbd_min_reobservable_landmarks, reobserved_dropped_);

    // Map contamination: static-map points inside a changed object's true volume, at its old
    // or at its new place.
    std::map<uint16_t, sim::GtObjectBox> sized;
    for (const auto& b : gt_.objects) sized.emplace(b.object_id, b);
    std::vector<ChangedVolume> volumes;
    std::vector<std::string> volume_names;
    for (const auto& m : gt_.moves)
    {
        if (!changes(m) || !sized.count(m.object_id)) continue;
        for (const auto* pose : {&m.from, &m.to})
        {
            if (!std::isfinite((*pose)[0])) continue;
            volume_names.push_back(m.name + (pose == &m.from ? "_old" : "_new") + "_" + m.event);
            ChangedVolume v;
            v.box = boxAt(sized.at(m.object_id), *pose);
            if (scene_ && m.object_id >= sim::label::kFirstObject &&
                static_cast<size_t>(m.object_id - sim::label::kFirstObject) < scene_->numObjects())
            {
                // The object's parts (table legs and top, shelf boards), not its bounding box.
                const size_t oi = m.object_id - sim::label::kFirstObject;
                sim::ObjectPose op;
                op.x = v.box.x_m;
                op.y = v.box.y_m;
                op.base_z = v.box.base_z_m;
                op.yaw = v.box.yaw_deg * M_PI / 180;
                op.present = true;
                sim::RgbdScene* scene = scene_.get();
                const uint16_t label = m.object_id;
                const double margin = p_.contamination_margin_m;
                const double band = p_.contamination_floor_band_m;
                const auto& rm = scene->room();
                const Eigen::Vector3d room_hi(rm.size_x_m, rm.size_y_m, rm.size_z_m);
                v.refine = [scene, oi, op, label, margin, band, room_hi](const Eigen::Vector3d& p)
                {
                    // A point this near a wall, the floor or the ceiling is that static surface
                    // (e.g. the wall behind a removed panel), like the floor band under a box.
                    const double room_d =
                        std::min(p.cwiseAbs().minCoeff(), (room_hi - p).cwiseAbs().minCoeff());
                    if (room_d < band) return false;
                    scene->setObjectPose(oi, op);
                    return scene->distanceToSurface(p, label) <= margin;
                };
            }
            volumes.push_back(std::move(v));
        }
    }
    std::vector<Eigen::Vector3f> pts;
    pts.reserve(map.xyz.size());
    for (const auto& p : map.xyz) pts.push_back(anchor(p.cast<double>()).cast<float>());
    ev.contamination =
        countContamination(pts, volumes, p_.contamination_margin_m, p_.contamination_floor_band_m);
    for (size_t k = 0; k < volumes.size(); ++k)
        ev.contamination_by_place.emplace_back(volume_names[k], ev.contamination.per_volume[k]);
    scene_version_ = static_cast<size_t>(-1);  // the refine tests moved objects
    return ev;
}

void RgbdEvaluator::writeTracks(const std::string& path) const
{
    std::map<uint16_t, sim::GtObjectBox> final_box;
    const double t_end = gt_.frames.empty() ? 0.0 : gt_.frames.back().time_s;
    for (const auto& b : gt_.objectsAt(t_end + kRowTimeTolerance_s)) final_box[b.object_id] = b;
    std::ostringstream o;
    o << "landmark,label,surface,first_frame,observations,observations_on_surface,true_x_m,"
         "true_y_m,true_z_m,truth_spread_m\n";
    char b[256];
    for (const auto& [id, t] : tracks_)
    {
        Eigen::Vector3d p = Eigen::Vector3d::Constant(kNaN);
        if (t.n_on_label)
        {
            p = t.sum_local / static_cast<double>(t.n_on_label);
            if (t.label >= sim::label::kFirstObject)
            {
                const auto f = final_box.find(t.label);
                p = f != final_box.end() && f->second.present
                        ? Eigen::Vector3d(boxFrame(f->second) * p)
                        : Eigen::Vector3d::Constant(kNaN);
            }
        }
        const auto nm = gt_.label_names.find(t.label);
        std::snprintf(b, sizeof(b), "%lld,%u,%s,%zu,%zu,%zu,%.4f,%.4f,%.4f,%.4f\n",
                      static_cast<long long>(id), t.label,
                      nm != gt_.label_names.end() ? nm->second.c_str() : "?", t.first_frame,
                      t.n_total, t.n_on_label, p.x(), p.y(), p.z(), t.spread());
        o << b;
    }
    core::writeFileAtomic(path, o.str());
}

}  // namespace dekf::app
