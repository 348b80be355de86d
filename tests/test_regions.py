from hfgat.regions import first_coordinator, members, region_count, region_of


def test_the_region_rule_partitions_the_swarm():
    for n in (1, 29, 30, 31, 500):
        for size in (1, 7, 30):
            regions = [members(r, n, size) for r in range(region_count(n, size))]
            assert sorted(u for m in regions for u in m) == list(range(n))
            assert all(region_of(u, size) == r for r, m in enumerate(regions) for u in m)
            assert all(m and m[0] == first_coordinator(r, size) for r, m in enumerate(regions))
