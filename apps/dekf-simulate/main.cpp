#include <dekf/app/SimulateApp.h>

int main(int argc, char** argv)
{
    return dekf::app::SimulateApp().main(argc, argv);
}
