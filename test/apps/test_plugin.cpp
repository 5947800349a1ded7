// A plugin library for the tests: registers backend "test_constant" when loaded, and unregisters
// it when unloaded (MRPT dlcloses plugins at exit).
#include <dekf/core/Stages.h>

namespace
{
class ConstantBackend : public dekf::core::Backend
{
   public:
    void configure(const dekf::core::Config& cfg, const std::string& section) override
    {
        x_ = cfg.getDouble(section, "x_m", 0.0);
    }
    void process(const dekf::core::Step&) override {}
    dekf::core::RobotEstimate robot() const override
    {
        dekf::core::RobotEstimate e;
        e.x[0] = x_;
        return e;
    }
    std::vector<dekf::core::LandmarkEstimate> landmarks() const override { return {}; }
    std::vector<dekf::core::StateEvent> takeEvents() override { return {}; }
    dekf::core::BackendStats stats() const override { return {}; }
    std::string policy() const override { return "constant"; }

   private:
    double x_ = 0;
};

const dekf::core::Registrar<dekf::core::Backend> kReg(
    dekf::core::backendRegistry(), "test_constant",
    [] { return std::make_unique<ConstantBackend>(); });
}  // namespace
