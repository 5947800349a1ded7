#include <dekf/backend/BackendParams.h>
#include <dekf/core/Trajectory.h>

#include <stdexcept>

namespace dekf::backend
{
const char* toString(Policy p)
{
    switch (p)
    {
        case Policy::Dynamic:
            return "dynamic";
        case Policy::AsNew:
            return "as_new";
        case Policy::Ignore:
            return "ignore";
        case Policy::Naive:
            return "naive";
        case Policy::Gated:
            return "gated";
    }
    return "?";
}

Policy policyFromString(const std::string& s)
{
    if (s == "dynamic") return Policy::Dynamic;
    if (s == "as_new") return Policy::AsNew;
    if (s == "ignore") return Policy::Ignore;
    if (s == "naive") return Policy::Naive;
    if (s == "gated") return Policy::Gated;
    throw std::invalid_argument("unknown policy '" + s + "'");
}

void BackendParams::load(const core::Config& cfg, const std::string& section)
{
    policy =
        cfg.getChoice(section, "policy", policy, {"dynamic", "as_new", "ignore", "naive", "gated"});
    association = cfg.getChoice(section, "association", association, {"nn", "jcbb", "descriptor"});
    pose = cfg.getChoice(section, "pose", pose, {"planar", "se3"});
    jacobians =
        cfg.getChoice(section, "jacobians", jacobians, {"current", "observability_constrained"});
    if (jacobians == "observability_constrained" && pose != "planar")
        cfg.fail(section, "jacobians", "observability_constrained needs pose = planar");
    DEKF_LOAD(cfg, section, *this, se3_prior_std_m_per_s);
    DEKF_LOAD(cfg, section, *this, se3_prior_std_deg_per_s);
    DEKF_LOAD(cfg, section, *this, gate_probability);
    DEKF_LOAD(cfg, section, *this, new_landmark_probability);
    DEKF_LOAD(cfg, section, *this, evidence_steps);
    DEKF_LOAD(cfg, section, *this, outgoing_evidence_steps);
    DEKF_LOAD(cfg, section, *this, relative_consistency);
    DEKF_LOAD(cfg, section, *this, core_bearing_test);
    DEKF_LOAD(cfg, section, *this, pose_confirmation_steps);
    if (pose_confirmation_steps < 0)
        cfg.fail(section, "pose_confirmation_steps", "violates pose_confirmation_steps >= 0");
    DEKF_LOAD(cfg, section, *this, dynamic_retire_steps);
    DEKF_LOAD(cfg, section, *this, dynamic_rejoin_observations);
    DEKF_LOAD(cfg, section, *this, initial_x_m);
    DEKF_LOAD(cfg, section, *this, initial_y_m);
    DEKF_LOAD(cfg, section, *this, initial_theta_deg);
    DEKF_LOAD(cfg, section, *this, initial_std_xy_m);
    DEKF_LOAD(cfg, section, *this, initial_std_theta_deg);
    visibility.load(cfg, section);
    DEKF_LOAD(cfg, section, *this, descriptor_ratio);
    DEKF_LOAD(cfg, section, *this, descriptor_max_distance);
    DEKF_LOAD(cfg, section, *this, descriptors_per_landmark);
    DEKF_LOAD(cfg, section, *this, descriptor_new_view_distance);
    DEKF_LOAD(cfg, section, *this, ingoing_agreement_m);
    DEKF_LOAD(cfg, section, *this, guided_radius_m);
    DEKF_LOAD(cfg, section, *this, observation_decorrelation_m);
    DEKF_LOAD(cfg, section, *this, landmark_view_wander_m);
    DEKF_LOAD(cfg, section, *this, ingoing_min_group);
    DEKF_LOAD(cfg, section, *this, refound_evidence_steps);
    DEKF_LOAD(cfg, section, *this, refound_min_group);
    DEKF_LOAD(cfg, section, *this, ingoing_old_place_check);
    DEKF_LOAD(cfg, section, *this, moved_object_search);
    DEKF_LOAD(cfg, section, *this, ingoing_group_extent_m);
    DEKF_LOAD(cfg, section, *this, ingoing_group_tolerance_m);
    DEKF_LOAD(cfg, section, *this, ingoing_group_window_steps);
    DEKF_LOAD(cfg, section, *this, static_floor_band_m);
    DEKF_LOAD(cfg, section, *this, max_updates_per_step);
    DEKF_LOAD(cfg, section, *this, update_iterations);
    DEKF_LOAD(cfg, section, *this, anchor_quorum);
    DEKF_LOAD(cfg, section, *this, anchor_sigma_ratio);
    DEKF_LOAD(cfg, section, *this, max_new_per_step);
    DEKF_LOAD(cfg, section, *this, max_landmarks);
    DEKF_LOAD(cfg, section, *this, target_matched_per_step);
    DEKF_LOAD(cfg, section, *this, evict_when_full);
    DEKF_LOAD(cfg, section, *this, quality_min_ratio);
    DEKF_LOAD(cfg, section, *this, depth_min_valid_fraction);
    core::checkRange(cfg, section, "depth_min_valid_fraction", depth_min_valid_fraction, 0, 1);
    DEKF_LOAD(cfg, section, *this, quality_min_attempts);
    core::checkRange(cfg, section, "quality_min_ratio", quality_min_ratio, 0, 1);
    if (quality_min_attempts < 1)
        cfg.fail(section, "quality_min_attempts", "violates quality_min_attempts >= 1");
    DEKF_LOAD(cfg, section, *this, prune_min_observations);
    DEKF_LOAD(cfg, section, *this, prune_window_steps);
    DEKF_LOAD(cfg, section, *this, forget_lost_steps);
    DEKF_LOAD(cfg, section, *this, image_margin_px);
    DEKF_LOAD(cfg, section, *this, depth_window_px);
    DEKF_LOAD(cfg, section, *this, depth_margin_sigma);
    DEKF_LOAD(cfg, section, *this, depth_margin_m);
    DEKF_LOAD(cfg, section, *this, outgoing_weak_steps);
    DEKF_LOAD(cfg, section, *this, outgoing_weak_min_hit_ratio);
    DEKF_LOAD(cfg, section, *this, outgoing_weak_view_distance_m);
    DEKF_LOAD(cfg, section, *this, outgoing_weak_appearance);
    core::checkNonNegative(cfg, section, "outgoing_weak_view_distance_m",
                           outgoing_weak_view_distance_m);
    core::checkRange(cfg, section, "outgoing_weak_min_hit_ratio", outgoing_weak_min_hit_ratio, 0,
                     1);
    if (!(descriptor_ratio > 0 && descriptor_ratio <= 1))
        cfg.fail(section, "descriptor_ratio", "violates 0 < descriptor_ratio <= 1");
    if (!(descriptor_max_distance > 0))
        cfg.fail(section, "descriptor_max_distance", "violates descriptor_max_distance > 0");
    if (descriptors_per_landmark < 1)
        cfg.fail(section, "descriptors_per_landmark", "violates descriptors_per_landmark >= 1");
    core::checkNonNegative(cfg, section, "descriptor_new_view_distance",
                           descriptor_new_view_distance);
    if (ingoing_min_group < 1)
        cfg.fail(section, "ingoing_min_group", "violates ingoing_min_group >= 1");
    if (refound_evidence_steps < 0)
        cfg.fail(section, "refound_evidence_steps", "violates refound_evidence_steps >= 0");
    if (refound_min_group < 0)
        cfg.fail(section, "refound_min_group", "violates refound_min_group >= 0");
    if (!(ingoing_group_extent_m > 0))
        cfg.fail(section, "ingoing_group_extent_m", "violates ingoing_group_extent_m > 0");
    if (!(ingoing_group_tolerance_m > 0))
        cfg.fail(section, "ingoing_group_tolerance_m", "violates ingoing_group_tolerance_m > 0");
    if (ingoing_group_window_steps < 0)
        cfg.fail(section, "ingoing_group_window_steps", "violates ingoing_group_window_steps >= 0");
    core::checkNonNegative(cfg, section, "static_floor_band_m", static_floor_band_m);
    core::checkNonNegative(cfg, section, "guided_radius_m", guided_radius_m);
    core::checkNonNegative(cfg, section, "observation_decorrelation_m",
                           observation_decorrelation_m);
    core::checkNonNegative(cfg, section, "landmark_view_wander_m", landmark_view_wander_m);
    if (!(ingoing_agreement_m > 0))
        cfg.fail(section, "ingoing_agreement_m", "violates ingoing_agreement_m > 0");
    for (const auto& [key, v] :
         {std::pair<const char*, int>{"max_updates_per_step", max_updates_per_step},
          {"max_new_per_step", max_new_per_step},
          {"max_landmarks", max_landmarks},
          {"target_matched_per_step", target_matched_per_step},
          {"prune_min_observations", prune_min_observations},
          {"forget_lost_steps", forget_lost_steps},
          {"depth_window_px", depth_window_px},
          {"outgoing_weak_steps", outgoing_weak_steps},
          {"anchor_quorum", anchor_quorum}})
        if (v < 0) cfg.fail(section, key, std::string("violates ") + key + " >= 0");
    if (update_iterations < 1)
        cfg.fail(section, "update_iterations", "violates update_iterations >= 1");
    if (!(anchor_sigma_ratio > 0 && anchor_sigma_ratio <= 1))
        cfg.fail(section, "anchor_sigma_ratio", "violates 0 < anchor_sigma_ratio <= 1");
    if (prune_window_steps < 1)
        cfg.fail(section, "prune_window_steps", "violates prune_window_steps >= 1");
    core::checkNonNegative(cfg, section, "image_margin_px", image_margin_px);
    core::checkNonNegative(cfg, section, "depth_margin_sigma", depth_margin_sigma);
    core::checkNonNegative(cfg, section, "depth_margin_m", depth_margin_m);
    // validate()
    if (!(gate_probability > 0 && gate_probability < 1))
        cfg.fail(section, "gate_probability", "violates 0 < gate_probability < 1");
    if (!(new_landmark_probability >= gate_probability && new_landmark_probability < 1))
        cfg.fail(section, "new_landmark_probability",
                 "violates gate_probability <= new_landmark_probability < 1");
    if (evidence_steps < 1) cfg.fail(section, "evidence_steps", "violates evidence_steps >= 1");
    if (outgoing_evidence_steps < 1)
        cfg.fail(section, "outgoing_evidence_steps", "violates outgoing_evidence_steps >= 1");
    if (dynamic_retire_steps < 0)
        cfg.fail(section, "dynamic_retire_steps", "violates dynamic_retire_steps >= 0");
    if (dynamic_rejoin_observations < 0)
        cfg.fail(section, "dynamic_rejoin_observations",
                 "violates dynamic_rejoin_observations >= 0");
    core::checkNonNegative(cfg, section, "initial_std_xy_m", initial_std_xy_m);
    core::checkNonNegative(cfg, section, "initial_std_theta_deg", initial_std_theta_deg);
    core::checkPositive(cfg, section, "se3_prior_std_m_per_s", se3_prior_std_m_per_s);
    core::checkPositive(cfg, section, "se3_prior_std_deg_per_s", se3_prior_std_deg_per_s);
}

void InnovationGates::set(double probability)
{
    for (int d = 1; d <= 3; ++d) d2_[d] = core::chi2Quantile(probability, d);
}

}  // namespace dekf::backend
