// libFuzzer target: the ground-truth readers. The input is five files separated by NUL bytes:
// the 2-D simulator's NAME.gt.tum (also read alone by readTum), NAME.gt_landmarks.csv and
// NAME.gt_moves.csv, then MRPT simul-landmarks' NAME.rawlog_ground_truth_robot_path.txt and
// NAME.rawlog_ground_truth.txt.
#include "FuzzSupport.h"

#include <dekf/core/GroundTruth.h>
#include <dekf/core/Trajectory.h>

#include <exception>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size)
{
    const auto parts = dekf::fuzz::split<5>(data, size, '\0');
    const auto put = [&](const std::string& name, const std::string& text)
    {
        return dekf::fuzz::writeInput(name, reinterpret_cast<const uint8_t*>(text.data()),
                                      text.size());
    };
    const std::string tum = put("a.gt.tum", parts[0]);
    put("a.gt_landmarks.csv", parts[1]);
    put("a.gt_moves.csv", parts[2]);
    const std::string b = put("b.rawlog_ground_truth_robot_path.txt", parts[3]);
    put("b.rawlog_ground_truth.txt", parts[4]);
    const std::string stem_a = tum.substr(0, tum.size() - std::string(".gt.tum").size());
    const std::string rawlog_b =
        b.substr(0, b.size() - std::string("_ground_truth_robot_path.txt").size());
    for (const std::string& rawlog : {stem_a + ".rawlog", rawlog_b}) try
        {
            (void)dekf::core::GroundTruth::loadBeside(rawlog);
        }
        catch (const std::exception&)
        {
        }
    try
    {
        (void)dekf::core::readTum(tum);
    }
    catch (const std::exception&)
    {
    }
    return 0;
}
