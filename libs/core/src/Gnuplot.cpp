#include <dekf/core/Gnuplot.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <stdexcept>

namespace dekf::core
{
bool gnuplotAvailable()
{
    return std::system("gnuplot --version > /dev/null 2>&1") == 0;
}

void runGnuplot(const std::string& script, const std::string& script_path)
{
    {
        std::ofstream f(script_path);
        if (!f) throw std::runtime_error("cannot write '" + script_path + "'");
        f << script;
    }
    const std::string err = script_path + ".log";
    const std::string cmd = "gnuplot '" + script_path + "' > '" + err + "' 2>&1";
    if (std::system(cmd.c_str()) != 0)
    {
        std::ifstream e(err);
        std::string msg((std::istreambuf_iterator<char>(e)), std::istreambuf_iterator<char>());
        throw std::runtime_error("gnuplot failed on '" + script_path + "': " + msg);
    }
    std::remove(err.c_str());
}
}  // namespace dekf::core
