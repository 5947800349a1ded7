#include <dekf/backend/Association.h>
#include <dekf/backend/Visibility.h>
#include <dekf/core/Trajectory.h>
#include <mrpt/math/CMatrixDynamic.h>
#include <mrpt/slam/data_association.h>

#include <Eigen/Cholesky>

namespace dekf::backend
{
using core::LandmarkId;

namespace
{
/// Landmarks predicted up to this factor beyond the sensor's maximum range are candidates:
/// the robot's uncertainty can bring them into range, and the gate decides.
constexpr double kCandidateRangeFactor = 1.2;
}  // namespace

std::vector<LandmarkId> MahalanobisAssociation::associate(const core::Step& step, LandmarkMap& map,
                                                          std::vector<double>&) const
{
    const EkfSlam& main = map.filter();
    const core::ObservationModel model = map.model();
    const int dim = map.dim();
    // Predictions of every static landmark inside the sensor's range, with their joint
    // covariance, associated by MRPT's NN or JCBB on the Mahalanobis distance.
    std::vector<LandmarkId> ids(step.observations.size(), core::kNoId);
    if (step.observations.empty()) return ids;
    const Eigen::MatrixXd R0 = step.observations.front().R;
    std::vector<const LandmarkRecord*> cand;
    std::vector<EkfSlam::Prediction> preds;
    for (const auto& [id, r] : map.records())
    {
        if (r.key < 0) continue;
        auto p = main.predict(r.key, model, step.T_robot_sensor, R0);
        core::SensorFieldOfView wide = step.fov;
        wide.max_range_m *= kCandidateRangeFactor;
        if (!insideFieldOfView(model, p.z_hat, wide)) continue;
        cand.push_back(&r);
        preds.push_back(std::move(p));
    }
    const size_t M = step.observations.size(), N = preds.size();
    std::vector<bool> assigned(M, false);
    if (N > 0)
    {
        mrpt::math::CMatrixDouble Z(M, dim), Y(N, dim), Ycov(N * dim, N * dim);
        for (size_t i = 0; i < M; ++i)
            for (int k = 0; k < dim; ++k) Z(i, k) = step.observations[i].z[k];
        // Joint covariance of the predictions, H P H^T plus R on the diagonal. H is zero but on
        // the robot's and the candidates' columns: the product is taken over those only, with
        // their covariance read from the main filter (the full P costs n^2 per call).
        const Eigen::Index pd = main.poseDim();
        std::vector<Eigen::Index> idx;
        for (Eigen::Index i = 0; i < pd; ++i) idx.push_back(i);
        for (size_t j = 0; j < N; ++j)
        {
            const Eigen::Index off = main.landmarkOffset(main.slotOf(preds[j].key));
            for (int k = 0; k < dim; ++k) idx.push_back(off + k);
        }
        Eigen::MatrixXd H = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(N) * dim,
                                                  static_cast<Eigen::Index>(idx.size()));
        for (size_t j = 0; j < N; ++j)
        {
            const Eigen::Index row = static_cast<Eigen::Index>(j) * dim;
            H.block(row, 0, dim, pd) = preds[j].H_x;
            H.block(row, pd + row, dim, dim) = preds[j].H_l;
            for (int k = 0; k < dim; ++k) Y(j, k) = preds[j].z_hat[k];
        }
        Eigen::MatrixXd C = H * main.covarianceOf(idx) * H.transpose();
        for (size_t j = 0; j < N; ++j)
            C.block(static_cast<Eigen::Index>(j) * dim, static_cast<Eigen::Index>(j) * dim, dim,
                    dim) += R0;
        for (Eigen::Index a = 0; a < C.rows(); ++a)
            for (Eigen::Index b = 0; b < C.cols(); ++b) Ycov(a, b) = C(a, b);
        mrpt::slam::TDataAssociationResults res;
        mrpt::slam::data_association_full_covariance(
            Z, Y, Ycov, res, jcbb_ ? mrpt::slam::assocJCBB : mrpt::slam::assocNN,
            mrpt::slam::metricMaha, p_.gate_probability, false);
        for (const auto& [obs_idx, pred_idx] : res.associations)
        {
            ids[obs_idx] = cand[pred_idx]->id;
            assigned[obs_idx] = true;
        }
        // An observation compatible with some landmark (but not associated) is ambiguous: it
        // is neither used nor added, as MRPT's kf-slam does with its new-landmark threshold.
        const double new2 = core::chi2Quantile(p_.new_landmark_probability, dim);
        for (size_t i = 0; i < M; ++i)
        {
            if (assigned[i]) continue;
            bool near = false;
            for (size_t j = 0; j < N && !near; ++j)
            {
                const Eigen::Index row = static_cast<Eigen::Index>(j) * dim;
                const Eigen::MatrixXd S = C.block(row, row, dim, dim);
                const Eigen::VectorXd nu =
                    innovation(model, step.observations[i].z, preds[j].z_hat);
                near = nu.dot(S.llt().solve(nu)) < new2;
            }
            if (near) ids[i] = kAmbiguous;  // skipped
        }
    }
    for (size_t i = 0; i < M; ++i)
        if (!assigned[i] && ids[i] == core::kNoId) ids[i] = map.newInternalId();
    return ids;
}

}  // namespace dekf::backend
