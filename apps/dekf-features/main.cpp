/// dekf-features: evaluates feature detectors on homography sequences (see docs/features.md).
#include <dekf/core/CommandLine.h>
#include <dekf/frontend/features/FeaturesApp.h>

#include <exception>
#include <iostream>

int main(int argc, char** argv)
{
    try
    {
        dekf::frontend::FeaturesApp app;
        if (!app.parse(argc, argv, std::cout)) return 0;
        app.run(std::cout);
        return 0;
    }
    catch (const std::exception& e)
    {
        std::cerr << "dekf-features: " << dekf::core::errorText(e) << "\n";
        return 1;
    }
}
