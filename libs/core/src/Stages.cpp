#include <dekf/core/Stages.h>

namespace dekf::core
{
const char* toString(LandmarkClass c)
{
    return c == LandmarkClass::Static ? "static" : "dynamic";
}

const char* toString(LandmarkState s)
{
    switch (s)
    {
        case LandmarkState::New:
            return "new";
        case LandmarkState::Existing:
            return "existing";
        case LandmarkState::Ingoing:
            return "ingoing";
        case LandmarkState::Outgoing:
            return "outgoing";
    }
    return "?";
}

const char* toString(MotionSource s)
{
    switch (s)
    {
        case MotionSource::None:
            return "none";
        case MotionSource::Odometry:
            return "odometry";
        case MotionSource::Visual:
            return "visual";
        case MotionSource::Fused:
            return "fused";
    }
    return "?";
}

Registry<Frontend>& frontendRegistry()
{
    // Never destroyed: plugins unregister from their static destructors, which may run
    // after this translation unit's statics when the plugin is dlclose'd at exit.
    static auto* r = new Registry<Frontend>("frontend");
    return *r;
}
Registry<Backend>& backendRegistry()
{
    // Never destroyed: plugins unregister from their static destructors, which may run
    // after this translation unit's statics when the plugin is dlclose'd at exit.
    static auto* r = new Registry<Backend>("backend");
    return *r;
}
Registry<Mapping>& mappingRegistry()
{
    // Never destroyed: plugins unregister from their static destructors, which may run
    // after this translation unit's statics when the plugin is dlclose'd at exit.
    static auto* r = new Registry<Mapping>("mapping");
    return *r;
}
mrpt::poses::CPose3D worldRobotPose(const RobotEstimate& r)
{
    if (!r.full) return mrpt::poses::CPose3D(r.x[0], r.x[1], 0.0, r.x[2], 0.0, 0.0);
    mrpt::math::CMatrixDouble44 M;
    M.asEigen() = r.T.matrix();
    return mrpt::poses::CPose3D(M);
}

}  // namespace dekf::core
