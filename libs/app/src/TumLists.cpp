// The TUM benchmark's lists and cameras (ImportApp.h): standard C++ only, so that the fuzz
// target fuzz_tum_lists compiles this file alone.
#include <dekf/app/ImportApp.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <stdexcept>

namespace fs = std::filesystem;

namespace dekf::app
{
std::optional<TumCamera> tumCamera(const std::string& name)
{
    // Published by the benchmark ("File Formats", intrinsic camera calibration of the Kinect),
    // distortion as k1, k2, p1, p2, k3.
    if (name == "fr1")
        return TumCamera{"fr1", 517.3, 516.5,
                         318.6, 255.3, {0.2624, -0.9531, -0.0054, 0.0026, 1.1633}};
    if (name == "fr2")
        return TumCamera{"fr2", 520.9, 521.0,
                         325.1, 249.7, {0.2312, -0.7849, -0.0033, -0.0001, 0.9172}};
    if (name == "fr3") return TumCamera{"fr3", 535.4, 539.2, 320.1, 247.6, {0, 0, 0, 0, 0}};
    return std::nullopt;
}

std::optional<std::string> guessTumCamera(const std::string& dir)
{
    // The folder's own name ("rgbd_dataset_freiburg1_desk", "tum_fr1_desk9"): the camera
    // number after freiburg or fr, as a word of its own (fr1user is no camera).
    std::string name;
    for (const auto& part : fs::path(dir).lexically_normal())
        if (!part.empty()) name = part.string();
    std::transform(name.begin(), name.end(), name.begin(),
                   [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
    static const std::regex re("(^|[^a-z0-9])(freiburg|fr)([123])($|[^a-z0-9])");
    std::smatch m;
    if (std::regex_search(name, m, re)) return "fr" + m[3].str();
    return std::nullopt;
}

std::vector<TumListEntry> readTumList(const std::string& path)
{
    std::ifstream f(path);
    if (!f)
        throw std::runtime_error(path +
                                 ": cannot read (a TUM RGB-D folder has rgb.txt and depth.txt)");
    std::vector<TumListEntry> out;
    std::string line;
    size_t n = 0;
    while (std::getline(f, line))
    {
        ++n;
        if (!line.empty() && line.back() == '\r') line.pop_back();
        const auto first = line.find_first_not_of(" \t");
        if (first == std::string::npos || line[first] == '#') continue;
        std::istringstream in(line);
        std::string ts, file, extra;
        in >> ts >> file;
        const bool more = static_cast<bool>(in >> extra);
        char* end = nullptr;
        const double t = std::strtod(ts.c_str(), &end);
        if (ts.empty() || file.empty() || more || *end != '\0' || !std::isfinite(t))
            throw std::runtime_error(path + ":" + std::to_string(n) +
                                     ": expected 'timestamp filename', got '" + line + "'");
        out.push_back({t, file, n});
    }
    return out;
}

}  // namespace dekf::app
