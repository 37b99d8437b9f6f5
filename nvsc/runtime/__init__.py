"""The bus runtime (``nvsc run``, ``nvsc node``): nodes, their clock and journals, the
supervisor that starts and watches them, and the merge of their journals into one run log."""
