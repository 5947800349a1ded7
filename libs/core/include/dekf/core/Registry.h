#pragma once
/// \file Registry.h
/// Named factories of stage implementations. An implementation registers itself when its
/// library loads (a static Registrar) and unregisters when it unloads, so that plugins loaded
/// with mrpt::system::loadPluginModules can be dlclose'd safely at exit.

#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <vector>

namespace dekf::core
{
class RegistryError : public std::runtime_error
{
   public:
    using std::runtime_error::runtime_error;
};

template <class Interface>
class Registry
{
   public:
    using Factory = std::function<std::unique_ptr<Interface>()>;

    explicit Registry(std::string stage) : stage_(std::move(stage)) {}

    void add(const std::string& name, Factory f)
    {
        std::lock_guard<std::mutex> lk(m_);
        if (factories_.count(name))
            throw RegistryError(stage_ + " implementation '" + name + "' registered twice");
        factories_[name] = std::move(f);
    }
    void remove(const std::string& name)
    {
        std::lock_guard<std::mutex> lk(m_);
        factories_.erase(name);
    }
    bool has(const std::string& name) const
    {
        std::lock_guard<std::mutex> lk(m_);
        return factories_.count(name) > 0;
    }
    std::vector<std::string> names() const
    {
        std::lock_guard<std::mutex> lk(m_);
        std::vector<std::string> n;
        for (const auto& kv : factories_) n.push_back(kv.first);
        return n;
    }
    /// Creates `name`; `where` says which config entry asked (for the error message).
    std::unique_ptr<Interface> create(const std::string& name, const std::string& where) const
    {
        Factory f;
        {
            std::lock_guard<std::mutex> lk(m_);
            auto it = factories_.find(name);
            if (it != factories_.end()) f = it->second;
        }
        if (!f)
        {
            std::string known;
            for (const auto& n : names()) known += (known.empty() ? "" : ", ") + n;
            throw RegistryError(where + ": unknown " + stage_ + " implementation '" + name +
                                "' (registered: " + (known.empty() ? std::string("none") : known) +
                                ")");
        }
        return f();
    }

   private:
    std::string stage_;
    mutable std::mutex m_;
    std::map<std::string, Factory> factories_;
};

/// Registers a factory for the lifetime of the enclosing library.
template <class Interface>
class Registrar
{
   public:
    Registrar(Registry<Interface>& r, std::string name, typename Registry<Interface>::Factory f)
        : r_(r), name_(std::move(name))
    {
        r_.add(name_, std::move(f));
    }
    ~Registrar() { r_.remove(name_); }
    Registrar(const Registrar&) = delete;
    Registrar& operator=(const Registrar&) = delete;

   private:
    Registry<Interface>& r_;
    std::string name_;
};

/// Loads external plugin libraries from an explicit list of paths; throws naming the path.
void loadPlugins(const std::vector<std::string>& paths);

}  // namespace dekf::core
