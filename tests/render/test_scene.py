"""Scene building: which geoms are visible, grouped by type, mesh polytopes, colours."""

import mujoco
import numpy as np
import pytest

from vtjax.render import scene as S


def test_visible_geoms_skip_hidden_group_and_transparent(prim_model):
    names = {prim_model.geom(g).name for g in S.visible_geoms(prim_model)}
    assert names == {"floor", "sphere", "capsule", "ellipsoid", "cylinder", "box", "prism"}


def test_groups_cover_every_visible_geom_once_by_type(prim_model):
    scene = S.scene_from_model(prim_model)
    assert sorted(scene.geom_ids) == sorted(S.visible_geoms(prim_model))
    for geom_type, ids in scene.groups:
        assert all(int(prim_model.geom_type[g]) == geom_type for g in ids)


def test_effective_rgba_matches_mujoco_visualiser(prim_model, prim_data):
    # Oracle: the rgba MuJoCo's own mjv_updateScene gives each geom.
    opt, cam, pert = mujoco.MjvOption(), mujoco.MjvCamera(), mujoco.MjvPerturb()
    opt.geomgroup[:] = 1
    scn = mujoco.MjvScene(prim_model, maxgeom=100)
    mujoco.mjv_updateScene(prim_model, prim_data, opt, pert, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
    rgba = S.effective_rgba(prim_model)
    seen = 0
    for i in range(scn.ngeom):
        g = scn.geoms[i]
        if g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
            np.testing.assert_allclose(rgba[g.objid], g.rgba, atol=1e-6)
            seen += 1
    assert seen >= 7


def test_mesh_polytope_contains_its_vertices_on_the_boundary(prim_model):
    scene = S.scene_from_model(prim_model)
    g = scene.ids_of(S.MESH)[0]
    mesh = int(prim_model.geom_dataid[g])
    v0, nv = prim_model.mesh_vertadr[mesh], prim_model.mesh_vertnum[mesh]
    verts = prim_model.mesh_vert[v0:v0 + nv]
    normals, offsets = np.asarray(scene.mesh_normals[0]), np.asarray(scene.mesh_offsets[0])
    slack = verts @ normals.T - offsets
    assert slack.max() < 1e-6  # every vertex inside every face plane
    assert np.all(np.isclose(slack, 0.0, atol=1e-6).sum(axis=1) >= 3)  # each vertex on >= 3 faces
    assert np.all(offsets > 0)  # the geom origin (mesh centre) is inside


def test_non_convex_mesh_is_refused():
    # An octahedron whose top apex is pushed down into the body: a dented, non-convex mesh.
    verts = "1 0 0  0 1 0  -1 0 0  0 -1 0  0 0 -0.3  0 0 -1"
    faces = "0 1 4  1 2 4  2 3 4  3 0 4  1 0 5  2 1 5  3 2 5  0 3 5"
    xml = f"""<mujoco><asset><mesh name="dent" vertex="{verts}" face="{faces}"/></asset>
      <worldbody><geom type="mesh" mesh="dent"/></worldbody></mujoco>"""
    with pytest.raises(ValueError, match="not convex"):
        S.scene_from_model(mujoco.MjModel.from_xml_string(xml))


def test_subtree_and_collision_geoms():
    xml = """<mujoco><worldbody><geom name="floor" type="plane" size="1 1 .1"/>
      <body name="arm"><geom name="a" size=".1"/><body><geom name="b" size=".1"/>
        <geom name="pad" type="box" size=".02 .02 .002"/></body></body>
      <body><geom name="obj" size=".1"/><geom name="ghost" size=".1" contype="0" conaffinity="0"/></body>
      </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    gid = lambda n: model.geom(n).id  # noqa: E731
    assert set(S.subtree_geoms(model, "arm")) == {gid("a"), gid("b"), gid("pad")}
    # Same-body geom "b" and non-colliding "ghost" are not felt by the pad.
    assert set(S.collision_geoms(model, gid("pad"))) == {gid("floor"), gid("a"), gid("obj")}
