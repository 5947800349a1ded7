#include <dekf/app/ExperimentApp.h>

int main(int argc, char** argv)
{
    return dekf::app::ExperimentApp().main(argc, argv);
}
