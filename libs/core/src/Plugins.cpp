#include <dekf/core/Registry.h>
#include <mrpt/system/os.h>

#include <sstream>

namespace dekf::core
{
void loadPlugins(const std::vector<std::string>& paths)
{
    for (const auto& p : paths)
    {
        std::string err;
        if (!mrpt::system::loadPluginModule(p, err))
            throw RegistryError("cannot load plugin library '" + p + "': " + err);
    }
}
}  // namespace dekf::core
