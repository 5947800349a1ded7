#pragma once
/// \file Association.h
/// Association phase: a landmark per observation. Landmark IDs, when the observations carry
/// them, are used as they are; the observations without ID are associated by one strategy:
///  - MahalanobisAssociation: MRPT's nearest neighbour or JCBB on the Mahalanobis distance of
///    the predictions of the landmarks in range, with their joint covariance;
///  - DescriptorAssociation: appearance descriptors (guided by position, then global with the
///    ratio test), docs/backend.md.
/// sortObservations then sorts the associated observations by what their landmark is (static,
/// dynamic, lost, parked, new).

#include <dekf/backend/BackendParams.h>
#include <dekf/backend/LandmarkMap.h>
#include <dekf/backend/StepObservations.h>

#include <vector>

namespace dekf::backend
{
class ChangeDetector;

class AssociationStrategy
{
   public:
    virtual ~AssociationStrategy() = default;
    /// Per observation without ID: its landmark, a new landmark's ID (or kNoId: a candidate the
    /// map management may add) or kAmbiguous; `distance` receives match distances where the
    /// strategy has them. Entries of observations with an ID are not to be used.
    virtual std::vector<core::LandmarkId> associate(const core::Step& step, LandmarkMap& map,
                                                    std::vector<double>& distance) const = 0;
};

/// MRPT's data_association_full_covariance (NN or JCBB, Mahalanobis metric) against the static
/// landmarks predicted within range; an unassociated observation within the new-landmark bound
/// of some landmark is ambiguous, the others are new landmarks (IDs from the map).
class MahalanobisAssociation final : public AssociationStrategy
{
   public:
    void configure(const BackendParams& p, bool jcbb)
    {
        p_ = p;
        jcbb_ = jcbb;
    }
    std::vector<core::LandmarkId> associate(const core::Step& step, LandmarkMap& map,
                                            std::vector<double>& distance) const override;

   private:
    BackendParams p_;
    bool jcbb_ = true;
};

/// Brute force over the kept views of every known landmark (static, dynamic and lost), one
/// observation per landmark (greedy by distance); unmatched observations are kNoId.
class DescriptorAssociation final : public AssociationStrategy
{
   public:
    void configure(const BackendParams& p) { p_ = p; }
    std::vector<core::LandmarkId> associate(const core::Step& step, LandmarkMap& map,
                                            std::vector<double>& distance) const override
    {
        return associate(step, map, distance, nullptr);
    }
    /// As above; `alternatives` (when given) receives StepAssociation::alternatives.
    std::vector<core::LandmarkId> associate(
        const core::Step& step, LandmarkMap& map, std::vector<double>& distance,
        std::vector<std::vector<std::pair<core::LandmarkId, double>>>* alternatives) const;

   private:
    BackendParams p_;
};

class Associator
{
   public:
    void configure(const BackendParams& p);
    /// Descriptor association serves the step when some observation has no ID and either the
    /// `association` key asks for it or a Point3D observation carries a descriptor.
    StepAssociation associate(const core::Step& step, LandmarkMap& map) const;

   private:
    Association kind_ = Association::Jcbb;
    bool alternatives_ = false;  ///< fill StepAssociation::alternatives (moved_object_search)
    MahalanobisAssociation mahalanobis_;
    DescriptorAssociation descriptor_;
};

/// The associated observations by what their landmark is (one observation per landmark and
/// step), with the bookkeeping of an observed landmark; `assoc` receives the landmark of each
/// observation that may be used. Parked landmarks count when within the gate of their frozen
/// place, lost ones when `detector` confirms that they were found again.
StepObservations sortObservations(const core::Step& step, const StepAssociation& a,
                                  LandmarkMap& map, ChangeDetector& detector,
                                  const InnovationGates& gates, core::BackendStats& stats,
                                  std::vector<core::LandmarkId>& assoc);

}  // namespace dekf::backend
